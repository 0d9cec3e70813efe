#version 330
// Composite of the per-component radiance textures (D, ID, IG, IS, H).
// The numpy twin of this shader is app/viewer/composite.py:composite_reference; keep
// the two in step, operation for operation (the GL tests compare them bit for
// bit on Mesa llvmpipe, which rounds float32 like numpy and flushes denormals).
//
//   1. texel: a non-finite channel (NaN, +-Inf) becomes 0
//   2. sum  = w_D*D + w_ID*ID + w_IG*IG + w_IS*IS + w_H*H  (this order, float32)
//   3. x    = sum * u_scale, u_scale = 2^exposure_stops (computed on the CPU);
//             NaN -> 0, +-Inf -> +-FLT_MAX (overflow of finite inputs)
//   u_mode 1 'linear' : write x (RGBA32F target)
//   u_mode 0 'display': tone map, clamp to [0, 1], sRGB OETF, 8-bit code
//             (RGBA8 target); see quantize() and the tone-mapping operators.
//
// Absent components are bound to a 1x1 zero texture with weight 0.
// Write to a linear (non-sRGB) framebuffer with GL_FRAMEBUFFER_SRGB disabled:
// the display output is already sRGB-encoded.

uniform sampler2D u_D;
uniform sampler2D u_ID;
uniform sampler2D u_IG;
uniform sampler2D u_IS;
uniform sampler2D u_H;
uniform float u_weights[5];     // D, ID, IG, IS, H
uniform float u_scale;          // 2^exposure_stops, float32
uniform int u_tonemap;          // 0 clip, 1 reinhard, 2 aces
uniform int u_mode;             // 0 display, 1 linear
uniform vec3 u_luminance;       // Rec. 709 luminance weights (metric/colour.py), float32
// u_srgb_thresholds[k] (k = 1..255): the smallest float32 x in [0, 1] whose
// 8-bit sRGB code is >= k under app/files/imageio.py's tonemap(); entry 0 is unused.
uniform float u_srgb_thresholds[256];

in vec2 v_uv;
out vec4 f_color;

const float FLT_MAX = 3.4028234663852886e38;

// Bit tests rather than isnan/isinf, which compilers may fold away.
bvec3 non_finite(vec3 x) {
    return greaterThanEqual(floatBitsToUint(x) & uvec3(0x7fffffffu), uvec3(0x7f800000u));
}

bvec3 is_nan(vec3 x) {
    return greaterThan(floatBitsToUint(x) & uvec3(0x7fffffffu), uvec3(0x7f800000u));
}

vec3 fetch(sampler2D component) {
    vec3 t = texture(component, v_uv).rgb;
    return mix(t, vec3(0.0), non_finite(t));
}

// The 8-bit code of num / den: the number of k in 1..255 with
// num >= threshold[k] * den (den > 0), by binary search; as a unorm8 value.
float quantize(float num, float den) {
    int code = 0;
    for (int step = 128; step > 0; step >>= 1) {
        if (num >= u_srgb_thresholds[code + step] * den) {
            code += step;
        }
    }
    return float(code) / 255.0;
}

void main() {
    vec3 sum = vec3(0.0);
    sum += u_weights[0] * fetch(u_D);
    sum += u_weights[1] * fetch(u_ID);
    sum += u_weights[2] * fetch(u_IG);
    sum += u_weights[3] * fetch(u_IS);
    sum += u_weights[4] * fetch(u_H);
    vec3 x = sum * u_scale;
    x = mix(x, vec3(0.0), is_nan(x));
    x = clamp(x, -FLT_MAX, FLT_MAX);

    if (u_mode == 1) {
        f_color = vec4(x, 1.0);
        return;
    }

    vec3 num;
    vec3 den;
    if (u_tonemap == 1) {
        // Reinhard (2002) global operator on Rec.709 luminance L:
        // c / (1 + L), so L maps to L / (1 + L) and hue is kept.
        vec3 c = clamp(x, 0.0, 1e30);
        float lum = u_luminance.r * c.r + u_luminance.g * c.g + u_luminance.b * c.b;
        num = c;
        den = vec3(1.0 + lum);
    } else if (u_tonemap == 2) {
        // ACES filmic, Narkowicz's (2015) fit, per channel:
        // x (2.51 x + 0.03) / (x (2.43 x + 0.59) + 0.14); >= 1 from x ~ 7.2 on.
        vec3 c = clamp(x, 0.0, 64.0);
        num = c * (2.51 * c + 0.03);
        den = c * (2.43 * c + 0.59) + 0.14;
    } else {
        // clip: the PNG writer's mapping (app/files/imageio.py tonemap).
        num = x;
        den = vec3(1.0);
    }
    f_color = vec4(quantize(num.r, den.r), quantize(num.g, den.g), quantize(num.b, den.b), 1.0);
}
