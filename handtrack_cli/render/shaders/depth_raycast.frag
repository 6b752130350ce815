#version 330 core
// Each fragment casts its pixel's ray against one exact primitive and writes
// the hit's linear eye depth (metres along the optical axis) into the R32F
// attachment; background stays at the clear value 0.0 (render.BACKGROUND).
// Pixels outside the hypothesis' own tile (a rectangle may reach into a
// neighbour's) are dropped first.
//
// The ray through tile pixel (u, v) is s (x, y, 1) in the camera frame,
// x = (u - cx) / fx, y = (v - cy) / fy, so a hit at parameter s has eye z = s.
// In the primitive's frame it is e + s d (e the camera centre, d = A^-1 (x, y,
// 1)). For well-conditioned roots the quadratic is solved about q = e + s0 d,
// the ray's point nearest the primitive's centre: x(t) = q + t d, s = s0 + t.
// RAYCAST_SPHERE: |x| = 1. RAYCAST_CONE: x^2 + y^2 = (1 + k z)^2, k = taper
// - 1, 0 <= z <= 1, closed by the discs z = 0 (radius 1) and z = 1 (radius
// taper). The nearest hit in front of the camera is kept; a ray that misses
// draws nothing; the depth test uses the hit's own window depth.

flat in mat3 to_local;
flat in vec3 local_eye;
flat in float cone_taper;
flat in vec2 tile_origin;
layout(location = 0) out float depth;

uniform vec4 camera;       // fx, fy, cx, cy of the tile camera, tile pixels
uniform vec2 tile_size;    // tile width, height, pixels
uniform vec2 depth_range;  // z_near, z_far, metres

const float MISS = 1e30;  // no hit yet

void main() {
    vec2 uv = gl_FragCoord.xy - 0.5 - tile_origin;
    if (any(lessThan(uv, vec2(-0.5))) || any(greaterThan(uv, tile_size - 0.5))) discard;  // a neighbour's
    vec3 d = to_local * vec3((uv - camera.zw) / camera.xy, 1.0);
    float a = dot(d, d);
#ifdef RAYCAST_SPHERE
    vec3 centre = vec3(0.0);
#else
    vec3 centre = vec3(0.0, 0.0, 0.5);
#endif
    float s0 = dot(centre - local_eye, d) / a;
    vec3 q = local_eye + s0 * d;
    float t_hit = MISS;
#ifdef RAYCAST_SPHERE
    float b = dot(q, d);
    float h = b * b - a * (dot(q, q) - 1.0);
    if (h >= 0.0) t_hit = (-b - sqrt(h)) / a;
#endif
#ifdef RAYCAST_CONE
    float k = cone_taper - 1.0;
    float rq = 1.0 + k * q.z;
    float ac = d.x * d.x + d.y * d.y - k * k * d.z * d.z;
    float b = q.x * d.x + q.y * d.y - k * d.z * rq;
    float c = q.x * q.x + q.y * q.y - rq * rq;
    float h = b * b - ac * c;
    if (h >= 0.0 && abs(ac) > 1e-12) {
        float sq = sqrt(h);
        for (int i = 0; i < 2; i++) {  // the side: the nearer root on the cone's finite, positive-radius part
            float t = (-b + (i == 0 ? -sq : sq)) / ac;
            float z = q.z + t * d.z;
            if (t > -s0 && t < t_hit && z >= 0.0 && z <= 1.0 && 1.0 + k * z > 0.0) t_hit = t;
        }
    }
    if (abs(d.z) > 1e-12) {
        for (int i = 0; i < 2; i++) {  // the end discs
            float zc = float(i);
            float t = (zc - q.z) / d.z;
            vec2 xy = q.xy + t * d.xy;
            float r = 1.0 + k * zc;
            if (t > -s0 && t < t_hit && dot(xy, xy) <= r * r) t_hit = t;
        }
    }
#endif
    float z = s0 + t_hit;
    if (t_hit >= MISS || z <= 0.0) discard;
    float n = depth_range.x, f = depth_range.y;
    gl_FragDepth = 0.5 * ((f + n) - 2.0 * f * n / z) / (f - n) + 0.5;
    depth = z;
}
