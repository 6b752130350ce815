#version 330 core
// Ray-cast primitives, many hypotheses in one pass (thesis 3.4; FORTH's
// tiled rendering), each primitive drawn through the rectangle that holds
// its projection: 2 triangles an instance, where a bounding box takes 12
// (llvmpipe's pass is bound by triangle setup).
//
// One instance = one primitive of one hypothesis. Its affine transform A, t
// maps the unit primitive (primitives.py: the sphere |x| = 1, the truncated
// cone of radius 1 at z = 0 and `taper` at z = 1) into the OpenCV camera
// frame (metres, x right, y down, z forward). With the tile camera K, the
// projection of an ellipsoid or of an ellipse in space is the conic whose
// dual matrix is C* = sum_i (K a_i)(K a_i)^T - (K c)(K c)^T (a_i its semi-
// axes, c its centre); the lines n . (u, v) = k tangent to it satisfy
// (n, -k) C* (n, -k)^T = 0, so its extent along any direction n is exact.
// The sphere's rectangle is its projection's extent along u and v; a cone
// is the convex hull of its end discs, so its rectangle is the two discs'
// joint extent along the projected axis and across it. Widened by MARGIN;
// a primitive reaching nearer than z_near covers the whole tile. The
// fragment shader casts each pixel's ray and drops pixels outside the tile.
//
// Tile pixels (OpenCV centres): u = fx X / Z + cx, v = fy Y / Z + cy; pixel
// (i, j) of tile (col, row) is framebuffer pixel (col w + i, row h + j),
// rows top-down (glReadPixels returns image row 0 first).

layout(location = 0) in vec3 position;   // rectangle corner: (0 | 1, 0 | 1, 0)
layout(location = 1) in vec4 row0;       // rows of the 3x4 affine transform
layout(location = 2) in vec4 row1;
layout(location = 3) in vec4 row2;
layout(location = 4) in float taper;     // cone top/base radius ratio (1 for spheres)
layout(location = 5) in float tile;      // tile index of the hypothesis

uniform vec4 camera;       // fx, fy, cx, cy of the tile camera, tile pixels
uniform vec2 tile_size;    // tile width, height, pixels
uniform vec2 grid_scale;   // tile width / framebuffer width, tile height / framebuffer height
uniform int grid_cols;     // tiles per framebuffer row
uniform vec2 depth_range;  // z_near, z_far, metres

flat out mat3 to_local;    // camera-frame direction -> primitive frame (A^-1)
flat out vec3 local_eye;   // the camera centre, primitive frame (-A^-1 t)
flat out float cone_taper; // top/base radius ratio
flat out vec2 tile_origin; // framebuffer pixel of the tile's pixel (0, 0)

const float MARGIN = 0.1;  // pixels added round the exact extent (float rounding)

// the interval of k = n . (u, v) over the conic with dual matrix cs
vec2 extent(mat3 cs, vec2 n) {
    float a = cs[2][2];
    float b = dot(n, cs[2].xy);
    float c = dot(n, mat2(cs) * n);
    float s = sqrt(max(b * b - a * c, 0.0));
    float k1 = (b + s) / a, k2 = (b - s) / a;
    return vec2(min(k1, k2), max(k1, k2));
}

mat3 dual_conic(vec3 a1, vec3 a2, vec3 a3, vec3 c) {
    return outerProduct(a1, a1) + outerProduct(a2, a2) + outerProduct(a3, a3) - outerProduct(c, c);
}

void main() {
    mat3 a = transpose(mat3(row0.xyz, row1.xyz, row2.xyz));
    vec3 t = vec3(row0.w, row1.w, row2.w);
    to_local = inverse(a);
    local_eye = to_local * -t;
    cone_taper = taper;

    mat3 k = mat3(camera.x, 0.0, 0.0, 0.0, camera.y, 0.0, camera.z, camera.w, 1.0);
    vec2 n1 = vec2(1.0, 0.0), n2 = vec2(0.0, 1.0);
    vec2 along, across;
    float nearest;
#ifdef RAYCAST_SPHERE
    mat3 cs = dual_conic(k * a[0], k * a[1], k * a[2], k * t);
    along = extent(cs, n1);
    across = extent(cs, n2);
    nearest = t.z - length(vec3(a[0].z, a[1].z, a[2].z));
#else
    vec3 base = k * t, top = k * (t + a[2]);
    mat3 cs0 = dual_conic(k * a[0], k * a[1], vec3(0.0), base);
    mat3 cs1 = dual_conic(taper * (k * a[0]), taper * (k * a[1]), vec3(0.0), top);
    vec2 axis = top.xy / top.z - base.xy / base.z;
    if (dot(axis, axis) > 1e-12) {
        n1 = normalize(axis);
        n2 = vec2(-n1.y, n1.x);
    }
    vec2 e0 = extent(cs0, n1), e1 = extent(cs1, n1);
    along = vec2(min(e0.x, e1.x), max(e0.y, e1.y));
    e0 = extent(cs0, n2);
    e1 = extent(cs1, n2);
    across = vec2(min(e0.x, e1.x), max(e0.y, e1.y));
    float lean = length(vec2(a[0].z, a[1].z));  // a disc's half extent in z per unit radius
    nearest = min(t.z - lean, t.z + a[2].z - abs(taper) * lean);
#endif
    vec2 uv;
    if (nearest < depth_range.x) {  // the projection is unbounded: the whole tile
        uv = mix(vec2(-0.5), tile_size - 0.5, position.xy);
    } else {
        along += vec2(-MARGIN, MARGIN);
        across += vec2(-MARGIN, MARGIN);
        uv = mix(along.x, along.y, position.x) * n1 + mix(across.x, across.y, position.y) * n2;
    }

    int ti = int(tile + 0.5);
    tile_origin = vec2(float(ti % grid_cols), float(ti / grid_cols)) * tile_size;
    vec2 window = tile_origin + uv + 0.5;  // pixel centre i lies at window x = i + 0.5
    gl_Position = vec4(2.0 * window * grid_scale / tile_size - 1.0, 0.0, 1.0);
}
