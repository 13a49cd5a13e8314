// The two baked sides into one atlas of twice the height (front rows [0, H), back [H, 2H)),
// texel for texel, so that a frame reads either side with one bilinear tap.
layout(binding = 0) uniform sampler2D src;
uniform int row0;               // first row of this side in the combined atlas
out vec4 frag;
void main() {
    frag = texelFetch(src, ivec2(gl_FragCoord.xy) - ivec2(0, row0), 0);
}
