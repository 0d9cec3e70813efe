#version 330
// One triangle that covers the viewport; no vertex buffer (draw 3 vertices).
// v_uv is (0, 0) at the bottom-left corner of the viewport and (1, 1) at the
// top-right, GL's convention. Textures are uploaded bottom row first
// (app/viewer/composite.py flips rows once, on upload), so the image's top row lands
// at the top of the viewport.
out vec2 v_uv;

void main() {
    vec2 p = vec2(float((gl_VertexID & 1) << 2) - 1.0,   // -1, 3, -1
                  float((gl_VertexID & 2) << 1) - 1.0);  // -1, -1, 3
    v_uv = 0.5 * p + 0.5;
    gl_Position = vec4(p, 0.0, 1.0);
}
