#version 330 core
// Mesh primitives (depth_tiles.vert): writes linear eye depth (metres along
// the optical axis) into the R32F attachment: exact metric depth, no
// decoding of the non-linear depth buffer. Background stays at the clear
// value 0.0 (render.BACKGROUND).

in float eye_z;
layout(location = 0) out float depth;

void main() {
    depth = eye_z;
}
