// Lightmapped surfaces through the camera (render/gl/lightmap.py): world position and
// normal as in scene_vs.glsl, plus the point's atlas coordinates. With SIDE_PER_TRIANGLE
// (triangles whose three vertex normals are equal) the side the camera sees is decided here:
// on a flat triangle n·(cam − x) is the camera's signed distance to its plane, the same at
// every point, so the provoking vertex's test is each pixel's (where the camera is not
// within round-off of the plane, i.e. the triangle not seen edge-on).
layout(location = 0) in vec3 in_pos;      // world position [m]
layout(location = 1) in vec3 in_nrm;      // world normal (unit)
layout(location = 2) in vec2 in_lm;       // atlas texture coordinates [0, 1]²
uniform mat4 view_proj;
#ifdef SIDE_PER_TRIANGLE
uniform vec3 cam_pos;                     // world [m]
flat out float v_back;                    // the other side's row offset: 0.5 (seen from behind) or 0
#else
out vec3 v_pos;
out vec3 v_nrm;
#endif
out vec2 v_lm;
invariant gl_Position;
void main() {
#ifdef SIDE_PER_TRIANGLE
    v_back = dot(normalize(in_nrm), normalize(cam_pos - in_pos)) < 0.0 ? 0.5 : 0.0;
#else
    v_pos = in_pos;
    v_nrm = in_nrm;
#endif
    v_lm = in_lm;
    gl_Position = view_proj * vec4(in_pos, 1.0);
}
