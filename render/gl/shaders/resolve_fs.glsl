// Box filter (Mitsuba's "box" rfilter): mean of the SUPERSAMPLE² sub-pixels of each pixel.
layout(binding = 0) uniform sampler2D hires;
out vec4 frag;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy) * SUPERSAMPLE;
    vec4 acc = vec4(0.0);
    for (int j = 0; j < SUPERSAMPLE; ++j)
        for (int i = 0; i < SUPERSAMPLE; ++i)
            acc += texelFetch(hires, p + ivec2(i, j), 0);
    frag = acc / float(SUPERSAMPLE * SUPERSAMPLE);
}
