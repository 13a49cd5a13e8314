// Depth pre-pass of the seed baseline (colour writes masked).
out vec4 frag;
void main() { frag = vec4(0.0); }
