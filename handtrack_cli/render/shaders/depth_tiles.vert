#version 330 core
// Mesh primitives, many hypotheses in one pass (thesis 3.4; FORTH's tiled
// rendering; `render.raycast = false`; depth_raycast.vert draws them exactly).
//
// One instance = one primitive of one hypothesis. Its affine transform maps
// the unit primitive (primitives.py) into the OpenCV camera frame (metres,
// x right, y down, z forward). The hypothesis' tile index places it in its
// tile of the framebuffer; gl_ClipDistance clips it to that tile.
//
// Pinhole projection in the tile (eqs. 3.20-3.26, OpenCV pixel centres):
//   u = fx X / Z + cx,   v = fy Y / Z + cy   (tile pixels)
//   x_ndc = 2 (u + 0.5) / tile_w - 1,  y_ndc = 2 (v + 0.5) / tile_h - 1
// y is not flipped: image row 0 is framebuffer row 0, so glReadPixels returns
// rows top-down. z_ndc maps [z_near, z_far] to [-1, 1] for the depth test.

layout(location = 0) in vec3 position;   // unit primitive vertex
layout(location = 1) in vec4 row0;       // rows of the 3x4 affine transform
layout(location = 2) in vec4 row1;
layout(location = 3) in vec4 row2;
layout(location = 4) in float taper;     // cylinder top/base radius ratio (1 for spheres)
layout(location = 5) in float tile;      // tile index of the hypothesis

uniform vec4 camera;       // fx, fy, cx, cy of the tile camera, tile pixels
uniform vec2 tile_size;    // tile width, height, pixels
uniform vec2 grid_scale;   // tile width / framebuffer width, tile height / framebuffer height
uniform int grid_cols;     // tiles per framebuffer row
uniform vec2 depth_range;  // z_near, z_far, metres

out float eye_z;           // metres along the optical axis

out gl_PerVertex {
    vec4 gl_Position;
    float gl_ClipDistance[4];
};

void main() {
    vec3 p = position;
    p.xy *= mix(1.0, taper, p.z);  // truncated cone: radius 1 at z = 0, taper at z = 1
    vec4 q = vec4(p, 1.0);
    vec3 c = vec3(dot(row0, q), dot(row1, q), dot(row2, q));
    eye_z = c.z;

    // clip coordinates in the tile (w = Z)
    float xt = (2.0 * camera.x * c.x + (2.0 * camera.z + 1.0) * c.z) / tile_size.x - c.z;
    float yt = (2.0 * camera.y * c.y + (2.0 * camera.w + 1.0) * c.z) / tile_size.y - c.z;
    float n = depth_range.x, f = depth_range.y;
    float zt = ((f + n) * c.z - 2.0 * f * n) / (f - n);

    // keep -w <= x_tile, y_tile <= w: nothing bleeds into a neighbouring tile
    gl_ClipDistance[0] = c.z + xt;
    gl_ClipDistance[1] = c.z - xt;
    gl_ClipDistance[2] = c.z + yt;
    gl_ClipDistance[3] = c.z - yt;

    // the tile's place in the framebuffer: x_fb = x_tile * s + (2 col + 1) s - 1 (times w)
    int t = int(tile + 0.5);
    vec2 cell = vec2(float(t % grid_cols), float(t / grid_cols));
    vec2 offset = (2.0 * cell + 1.0) * grid_scale - 1.0;
    gl_Position = vec4(xt * grid_scale.x + offset.x * c.z, yt * grid_scale.y + offset.y * c.z, zt, c.z);
}
