#version 330 core
// Writes linear eye depth (metres along the optical axis) into the R32F
// attachment: exact metric depth, no decoding of the non-linear depth buffer.
// Background stays at the clear value 0.0 (render.BACKGROUND).
//
// RAYCAST (with RAYCAST_SPHERE or RAYCAST_CONE): the fragment belongs to the
// primitive's bounding box. The ray from the eye e through the box's point q
// (both in the primitive's frame) is x(t) = q + t d, d = q - e; the eye is at
// t = -1. Its first hit with the exact surface is found in closed form; since
// the eye is the camera centre, the hit's eye z is (1 + t) times q's. A ray
// that misses draws nothing; the depth test uses the hit's own window depth.
// The sphere is |x| = 1; the truncated cone x^2 + y^2 = (1 + k z)^2,
// k = taper - 1, 0 <= z <= 1, closed by the discs z = 0 (radius 1) and z = 1
// (radius taper).

in float eye_z;
layout(location = 0) out float depth;
#ifdef RAYCAST
in vec3 local_point;
flat in vec3 local_eye;
flat in float cone_taper;
uniform vec2 depth_range;  // z_near, z_far, metres

const float MISS = 1e30;  // no hit yet
#endif

void main() {
#ifdef RAYCAST
    vec3 q = local_point;
    vec3 d = q - local_eye;
    float t_hit = MISS;
#ifdef RAYCAST_SPHERE
    float a = dot(d, d);
    float b = dot(q, d);
    float h = b * b - a * (dot(q, q) - 1.0);
    if (h >= 0.0) t_hit = (-b - sqrt(h)) / a;
#endif
#ifdef RAYCAST_CONE
    float k = cone_taper - 1.0;
    float rq = 1.0 + k * q.z;
    float a = d.x * d.x + d.y * d.y - k * k * d.z * d.z;
    float b = q.x * d.x + q.y * d.y - k * d.z * rq;
    float c = q.x * q.x + q.y * q.y - rq * rq;
    float h = b * b - a * c;
    if (h >= 0.0 && abs(a) > 1e-12) {
        float sq = sqrt(h);
        for (int i = 0; i < 2; i++) {  // the side: the nearer root on the cone's finite, positive-radius part
            float t = (-b + (i == 0 ? -sq : sq)) / a;
            float z = q.z + t * d.z;
            if (t > -1.0 && t < t_hit && z >= 0.0 && z <= 1.0 && 1.0 + k * z > 0.0) t_hit = t;
        }
    }
    if (abs(d.z) > 1e-12) {
        for (int i = 0; i < 2; i++) {  // the end discs
            float zc = float(i);
            float t = (zc - q.z) / d.z;
            vec2 xy = q.xy + t * d.xy;
            float r = 1.0 + k * zc;
            if (t > -1.0 && t < t_hit && dot(xy, xy) <= r * r) t_hit = t;
        }
    }
#endif
    if (t_hit >= MISS || t_hit <= -1.0) discard;
    float z = (1.0 + t_hit) * eye_z;
    float n = depth_range.x, f = depth_range.y;
    gl_FragDepth = 0.5 * ((f + n) - 2.0 * f * n / z) / (f - n) + 0.5;
    depth = z;
#else
    depth = eye_z;
#endif
}
