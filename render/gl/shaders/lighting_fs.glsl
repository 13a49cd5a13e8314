// One-pass lighting: every measure ij of every model lights the fragment (DESIGN §8).
// Compile-time switches (renderer.GLOptions.defines): LOOKUP_{CENTRE,FOOTPRINT,SAMPLES},
// FILTER_{LINEAR,NEAREST}, KA (= √K nodes per axis), SHADOW_{NONE,HARD,PCF,PER_SAMPLE},
// STORAGE_SRGBE, MATERIAL_{DIFFUSE,ROUGHPLASTIC,GLOSSY}, N_MODELS, N_LAYERS, BASELINE, BAKE
// (diffuse only: the lightmap atlas, both sides of each texel's point; see main), TONEMAP
// (the radiance through display_encode.glsl into the 8-bit display target).
//
// Physics (nearfield/model.py). In a model's frame S is z = z_s, M is z = z_s + d. A point
// x with Δz = x_z − z_s > 0 and α = d/Δz sees the ray from y ∈ S meet M at
// s(y) = (1 − α)·y + α·x. Irradiance from measure ij:
//   exact model:  E_ij(x) = (d²/Δz³) Σ_kl L_ijkl ∫ φ_ij(y) χ_kl(s(y)) n·(y − x) dy
//     (L̂ = Σ Lφχ/G with G = d²/R⁴, R = r·d/Δz, cosθ_y = Δz/r, cosθ_x = n·(y−x)/r:
//      L̂ cosθ_y cosθ_x/r² = Σ Lφχ · d²/Δz³ · n·(y−x));
//   shift-invariant model: the same with L^a and the factor Δz·n·(y−x)/r⁴ instead.
// LOOKUP_SAMPLES integrates ∫φ_ij(y)(…)dy with KA×KA product nodes y = c_ij + h·(ξ_a, ξ_b):
// ξ_a = F⁻¹((a+½)/KA) (stratified inverse-CDF midpoints of φ, weight 1/KA each, stratum
// width Δξ_a = F⁻¹((a+1)/KA) − F⁻¹(a/KA)); with FILTER_LINEAR the texture part of each
// stratum is averaged exactly over the stratum's image on M (width Δξ·h·|1−α|, a box
// against box cells: a remapped bilinear fetch, see stratum_coord) — exact while that
// image is ≤ 1 texel; FILTER_NEAREST takes χ at the node (midpoint rule).
// LOOKUP_CENTRE (the seed): measure ij is a point light at c_ij with radiance
// L^a(cell of s(c_ij)) toward x and ∫φ_ij = h_u·h_v:  E = h_u h_v L^a cosθ_y cosθ_x / r².
// LOOKUP_FOOTPRINT: the same point light with L^a averaged over the support's image on M,
// a box of width w_φ·h·|1−α| (w_φ = √(12·Var φ), the box with φ's variance; 1.22 for the
// bell): exact box average while it is ≤ 1 texel, trilinear mip level log2(width) beyond.
// Signed coefficients are summed as they are (no clamping before the sum).
// Work is skipped only where it adds exactly 0: outside a model's beam hull (in_beam) the
// layer loop is empty, and a layer whose lookups all fall outside its image (reaches) is
// passed over (tests/render/test_gl_beam.py: images equal bit for bit).

#ifdef BAKE
// the lightmap bake (render/gl/lightmap.py): one fragment per atlas texel, at the chart point
// P(u, v) = p0 + u·e1 + v·e2, (u, v) clamped to the chart's domain (the unit square, or the
// triangle u, v ≥ 0, u + v ≤ 1), normal the linear interpolation of the vertex normals (what
// the rasteriser's perspective-correct interpolation gives at that point)
in vec2 v_uv;
flat in vec3 v_p0;
flat in vec3 v_e1;
flat in vec3 v_e2;
flat in vec3 v_n0;
flat in vec3 v_n1;
flat in vec3 v_n2;
flat in float v_kind;                           // 0: square, 1: triangle
flat in vec3 v_rgb;
flat in vec4 v_par;
layout(location = 0) out vec4 frag;             // seen from the side the normal points to
layout(location = 1) out vec4 frag_back;        // seen from the other side
#else
in vec3 v_pos;
in vec3 v_nrm;
flat in vec3 v_rgb;
flat in vec4 v_par;
out vec4 frag;
#endif
#ifdef TONEMAP
DISPLAY_ENCODE
#endif

uniform vec3 cam_pos;                           // world [m]
uniform mat4 world_to_model[N_MODELS];          // rigid
uniform vec4 model_geo[N_MODELS];               // (z_s, d, h_u, h_v) [m]
uniform vec4 model_info[N_MODELS];              // (first layer, layer count, kind (1 = shift-invariant), w_φ)
uniform vec4 model_shadow[N_MODELS];            // (shadow texel angle [rad], first shadow layer, -, -)
uniform vec4 model_beam[2 * N_MODELS];          // [2m]: box of the centres c_ij on S (u_lo, v_lo, u_hi, v_hi);
                                                // [2m+1]: box on M of every layer's image + 2 texels [m]
uniform vec4 layer_px[N_LAYERS];                // (s0, t0, 1/pitch_s, 1/pitch_t) of image ij on M
uniform vec4 layer_c[N_LAYERS];                 // (u_c, v_c, -, -) measure centre c_ij on S
uniform vec4 nodes[N_MODELS * KA];              // (ξ, Δξ, weight, -) in units of h
uniform float shadow_far;                       // [m], linear depth scale of the shadow maps
uniform float shadow_size;                      // texels per side
uniform vec2 tex_size;                          // measure texture layer size (texels)
uniform float tex_scale;                        // texel value × tex_scale = coefficient (2^k)

layout(binding = 0) uniform sampler2DArray meas;        // coefficients, one layer per measure
layout(binding = 2) uniform sampler2D shadow_mats;      // P·V per shadow layer (4 texels each)
#ifdef MATERIAL_ROUGHPLASTIC
layout(binding = 6) uniform sampler2D plastic_tables;   // per row: t(μ_i) for i < 64, then R_int
#endif
#ifdef BASELINE
layout(binding = 3) uniform sampler2DShadow shadow_b0;  // the seed: one 2D depth map per measure
layout(binding = 4) uniform sampler2DShadow shadow_b1;
layout(binding = 5) uniform sampler2DShadow shadow_b2;
uniform int first_layer;                                // this pass's three measures
uniform int pass_count;
#else
layout(binding = 1) uniform sampler2DArrayShadow shadow_tex;
#endif

SRGBE_DECODE

// -- measure texture lookups; q in texel units of level 0 (texel k covers [k, k+1)) ------
vec3 fetch(int layer, ivec2 q, int lod) {
    ivec2 sz = textureSize(meas, lod).xy;
    if (any(lessThan(q, ivec2(0))) || any(greaterThanEqual(q, sz))) return vec3(0.0);
#ifdef STORAGE_SRGBE
    return srgbe_decode(texelFetch(meas, ivec3(q, layer), lod));
#else
    return texelFetch(meas, ivec3(q, layer), lod).rgb * tex_scale;
#endif
}

vec3 lookup_nearest(int layer, vec2 q, int lod) {
    return fetch(layer, ivec2(floor(q / float(1 << lod))), lod);
}

vec3 lookup_bilinear(int layer, vec2 q, float lod) {
#ifdef STORAGE_SRGBE
    // decode, then filter (8-bit codes cannot be interpolated): manual (tri)linear
    int l0 = int(floor(lod));
    vec3 acc[2];
    for (int k = 0; k < 2; ++k) {
        int l = l0 + k;
        vec2 ql = q / float(1 << l) - 0.5;
        vec2 f = ql - floor(ql);
        ivec2 i0 = ivec2(floor(ql));
        vec3 a = fetch(layer, i0, l), b = fetch(layer, i0 + ivec2(1, 0), l);
        vec3 c = fetch(layer, i0 + ivec2(0, 1), l), d = fetch(layer, i0 + ivec2(1, 1), l);
        acc[k] = mix(mix(a, b, f.x), mix(c, d, f.x), f.y);
        if (lod == float(l0)) { acc[1] = acc[0]; break; }
    }
    return mix(acc[0], acc[1], lod - float(l0));
#else
    return textureLod(meas, vec3(q / tex_size, float(layer)), lod).rgb * tex_scale;
#endif
}

// Box average of width w (texels, ≤ 1) of box cells around p, as one bilinear fetch (per
// axis): the nearest cell boundary b gets the weight t = clamp((p − b)/w + ½, 0, 1) for
// cell b, which a linear fetch at b − ½ + t applies.
float stratum_coord(float p, float w) {
    float b = floor(p + 0.5);
    float t = clamp((p - b) / max(min(w, 1.0), 1e-6) + 0.5, 0.0, 1.0);
    return b - 0.5 + t;
}

// -- reach of a measure's lookups ------------------------------------------------------------
// Whether any lookup of layer L at the model-frame point x can read a texel of its image:
// the lookups lie within ext (texels) of s(c_ij) = c + α(x − c), and a (bi)linear or
// nearest lookup a texel or more outside [0, tex_size] reads the zero border (texels past
// the image are zero padding). ext: the support's image half width |1 − α|·h·r_h (r_h in
// units of h) plus r_t texels.
bool reaches(int L, vec2 xy, float alpha, vec2 h, float r_h, float r_t) {
    vec4 px = layer_px[L];
    vec2 cc = layer_c[L].xy;
    vec2 p = (cc + alpha * (xy - cc) - px.xy) * px.zw;
    vec2 ext = abs(1.0 - alpha) * r_h * h * px.zw;
#ifdef LOOKUP_FOOTPRINT
    ext = vec2(max(ext.x, ext.y));              // the mip level follows the wider axis
#endif
    ext += r_t;
    return !(any(lessThan(p + ext, vec2(0.0))) || any(greaterThan(p - ext, tex_size)));
}

// Whether x lies in model m's beam hull: some y of the centres' box widened by r_h·h on S
// and some s of the images' box on M with s = (1 − α)·y + α·x (per axis: α·x within
// s − (1 − α)·y's range). Every layer that reaches x (above) implies it: its lookups s'
// = s(c_ij) + δ, |δ| ≤ |1 − α|·r_h·h, are such points with y = c_ij + δ/(1 − α).
bool in_beam(int m, vec2 xy, float alpha, vec2 h, float r_h) {
    vec4 bs = model_beam[2 * m] + vec4(-h, h) * r_h, bm = model_beam[2 * m + 1];
    float oma = 1.0 - alpha;
    vec2 a = oma * bs.xy, b = oma * bs.zw;
    vec2 lo = bm.xy - max(a, b), hi = bm.zw - min(a, b);
    vec2 ax = alpha * xy;
    return all(greaterThanEqual(ax, lo)) && all(lessThanEqual(ax, hi));
}

// -- shadows -------------------------------------------------------------------------------
mat4 shadow_matrix(int k) {
    return mat4(texelFetch(shadow_mats, ivec2(0, k), 0), texelFetch(shadow_mats, ivec2(1, k), 0),
                texelFetch(shadow_mats, ivec2(2, k), 0), texelFetch(shadow_mats, ivec2(3, k), 0));
}

// visibility of shadow layer k from world point xw (already offset along the normal)
float visibility(int k, vec3 xw, int slot) {
#ifdef SHADOW_NONE
    return 1.0;
#else
    vec4 c = shadow_matrix(k) * vec4(xw, 1.0);
    if (c.w <= 0.0) return 1.0;
    vec2 uv = c.xy / c.w * 0.5 + 0.5;
    if (any(lessThan(uv, vec2(0.0))) || any(greaterThan(uv, vec2(1.0)))) return 1.0;
    float ref = c.w / shadow_far * (1.0 - 2e-4);
#ifdef BASELINE
    vec3 p = vec3(uv, ref);
    return slot == 0 ? texture(shadow_b0, p) : (slot == 1 ? texture(shadow_b1, p) : texture(shadow_b2, p));
#else
#ifdef SHADOW_PCF
    // four bilinear depth-compare taps at ±½ texel: a 3×3-texel tent, weights (1,2,1)⊗(1,2,1)/16
    float h = 0.5 / shadow_size;
    return 0.25 * (texture(shadow_tex, vec4(uv + vec2(-h, -h), float(k), ref))
                 + texture(shadow_tex, vec4(uv + vec2(h, -h), float(k), ref))
                 + texture(shadow_tex, vec4(uv + vec2(-h, h), float(k), ref))
                 + texture(shadow_tex, vec4(uv + vec2(h, h), float(k), ref)));
#else
    return texture(shadow_tex, vec4(uv, float(k), ref));
#endif
#endif
#endif
}

// -- BSDFs (Mitsuba 3's, two-sided; wi toward the light, wo toward the viewer, both unit,
//    in a frame where n is the shading normal turned toward the viewer). f_r without cosθ.
float fresnel_dielectric(float cos_i, float eta) {   // unpolarised, from outside, eta = n_int/n_ext
    float s2 = (1.0 - cos_i * cos_i) / (eta * eta);
    if (s2 >= 1.0) return 1.0;
    float ct = sqrt(1.0 - s2);
    float rs = (cos_i - eta * ct) / (cos_i + eta * ct);
    float rp = (eta * cos_i - ct) / (eta * cos_i + ct);
    return 0.5 * (rs * rs + rp * rp);
}
float ggx_d(float cos_m, float a) {
    if (cos_m <= 0.0) return 0.0;
    float c2 = cos_m * cos_m, a2 = a * a;
    float t = (1.0 - c2) / a2 + c2;
    return 1.0 / (3.14159265358979 * a2 * t * t);
}
float smith_g1(float cos_v, float dot_vm, float a) {
    if (dot_vm * cos_v <= 0.0) return 0.0;
    float t2 = (1.0 - cos_v * cos_v) / (cos_v * cos_v) * a * a;
    return 2.0 / (1.0 + sqrt(1.0 + t2));
}
vec3 brdf(vec3 n, vec3 wi, vec3 wo) {
    float ci = dot(n, wi), co = dot(n, wo);
    if (ci <= 0.0 || co <= 0.0) return vec3(0.0);
#ifdef MATERIAL_DIFFUSE
    return v_rgb * 0.318309886183791;
#else
    float a = v_par.x;
    vec3 H = normalize(wi + wo);
    float cm = dot(n, H);
    float DG = ggx_d(cm, a) * smith_g1(co, dot(wo, H), a) * smith_g1(ci, dot(wi, H), a);
#ifdef MATERIAL_GLOSSY
    // roughconductor, material "none" (F = 1), specular_reflectance = reflectance
    return v_rgb * DG / (4.0 * ci * co);
#else
    // roughplastic (nonlinear = false), as Mitsuba 3: specular F·D·G/(4 cosθ_i cosθ_o)·specular
    // plus the diffuse ρ/(1 − R_int)·t(cosθ_i)·t(cosθ_o)/(π η²), with t the rough interface's
    // transmittance tabulated at μ_i = i/63 and interpolated linearly (lerp_gather), and R_int
    // its internal diffuse reflectance (renderer.rough_plastic_table computes both).
    float eta = v_par.z / 1.000277;
    float F = fresnel_dielectric(dot(wo, H), eta);
    float spec = v_par.y * F * DG / (4.0 * ci * co);
    int row = int(v_par.w);
    float r_int = texelFetch(plastic_tables, ivec2(64, row), 0).r;
    float xi = ci * 63.0, xo = co * 63.0;
    int ii = min(int(xi), 62), io = min(int(xo), 62);
    float ti = mix(texelFetch(plastic_tables, ivec2(ii, row), 0).r,
                   texelFetch(plastic_tables, ivec2(ii + 1, row), 0).r, xi - float(ii));
    float to = mix(texelFetch(plastic_tables, ivec2(io, row), 0).r,
                   texelFetch(plastic_tables, ivec2(io + 1, row), 0).r, xo - float(io));
    return vec3(spec) + v_rgb / (1.0 - r_int) * ti * to * 0.318309886183791 / (eta * eta);
#endif
#endif
}

#ifdef BAKE
// BAKE: the irradiance of the other side (normal −nw), summed in the same loop: every term
// is the one the per-pixel shader computes with −nw (negating n negates each dot product
// exactly, so its test, |n·(y − x)| and its sum are those of the per-pixel shader)
vec3 acc_b;
#endif

// Outgoing radiance toward wo_w (unit, world) of the surface point xw (world) with the unit
// shading normal nw, already turned toward the viewer's side (two-sided surfaces).
vec3 shade(vec3 xw, vec3 nw, vec3 wo_w) {
    vec3 acc = vec3(0.0);   // diffuse: irradiance [W m⁻²]; others: outgoing radiance
#ifdef BAKE
    acc_b = vec3(0.0);
#endif
#ifdef BASELINE
    int m_lo = 0, m_hi = N_MODELS;
#else
    int m_lo = 0, m_hi = N_MODELS;
#endif
    for (int m = m_lo; m < m_hi; ++m) {
        mat4 W = world_to_model[m];
        vec3 x = (W * vec4(xw, 1.0)).xyz;
        vec3 n = mat3(W) * nw;
        vec3 wo = mat3(W) * wo_w;
        vec4 g = model_geo[m];
        float zs = g.x, d = g.y, hu = g.z, hv = g.w;
        float dz = x.z - zs;
        if (dz <= 1e-9 * d) continue;
        float alpha = d / dz;
        float first = model_info[m].x, count = model_info[m].y, kind = model_info[m].z;
        // normal offset against shadow acne: 1.5 shadow texels at this depth
        float off = 1.5 * model_shadow[m].x * dz;
        // reach of the lookups around s(c_ij) (see reaches): samples, the largest |ξ| of
        // the nodes (the strata are symmetric about 0) + 1 texel of stratum remap + ½ of
        // bilinear reach; footprint, twice the box (trilinear reads the next coarser level)
        // + 1 texel; centre, the bilinear ½ texel
#if defined(LOOKUP_SAMPLES)
        float r_h = max(abs(nodes[m * KA].x), abs(nodes[m * KA + KA - 1].x)), r_t = 2.0;
#elif defined(LOOKUP_FOOTPRINT)
        float r_h = 2.0 * model_info[m].w, r_t = 2.0;
#else
        float r_h = 0.0, r_t = 1.0;
#endif
#ifdef BASELINE
        int L_lo = max(first_layer, int(first)), L_hi = min(first_layer + pass_count, int(first + count));
#else
        int L_lo = int(first), L_hi = int(first + count);
#endif
        // outside the beam hull no layer reaches x: the layer loop gets no iterations (a
        // loop ends once all its lanes have, where a skipped branch may still run under a
        // mask, as on llvmpipe); inside it, the layers that do not reach x are skipped
        if (!in_beam(m, x.xy, alpha, vec2(hu, hv), r_h)) L_hi = L_lo;
        for (int L = L_lo; L < L_hi; ++L) {
            if (!reaches(L, x.xy, alpha, vec2(hu, hv), r_h, r_t)) continue;
            vec4 px = layer_px[L];
            vec2 cc = layer_c[L].xy;
            vec3 cd = vec3(cc, zs) - x;
            float side = dot(n, cd) >= 0.0 ? 1.0 : -1.0;
            vec3 xs = xw + nw * side * off;
#ifdef BAKE
            // the other side's shadow lookup point: the same one, except where c_ij lies in
            // the tangent plane (n·cd = 0: each side offsets along its own normal)
            vec3 xs_b = dot(n, cd) == 0.0 ? xw - nw * off : xs;
#endif
#ifdef BASELINE
            int slot = L - first_layer;
#else
            int slot = 0;
#endif
#ifdef LOOKUP_SAMPLES
#if !defined(SHADOW_PER_SAMPLE)
            float vis = visibility(L, xs, slot);
#ifdef BAKE
            float vis_b = xs_b == xs ? vis : visibility(L, xs_b, slot);
            if (vis <= 0.0 && vis_b <= 0.0) continue;
#else
            if (vis <= 0.0) continue;
#endif
#endif
            float gexact = d * d / (dz * dz * dz);
            float oma = 1.0 - alpha;
            float nz = -n.z * dz;                        // n_z·(z_s − x_z)
            // y = c_ij + h·(ξ_a, ξ_b): every per-axis quantity is computed once per axis
            float qv[KA], ndv[KA], dv2[KA], yv[KA];
            for (int b = 0; b < KA; ++b) {
                vec4 nb = nodes[m * KA + b];
                yv[b] = cc.y + hv * nb.x;
                float dvb = yv[b] - x.y;
                ndv[b] = n.y * dvb;
                dv2[b] = dvb * dvb + dz * dz;
                float pv = (oma * yv[b] + alpha * x.y - px.y) * px.w;
#ifdef FILTER_LINEAR
                qv[b] = stratum_coord(pv, nb.y * hv * abs(oma) * px.w);
#else
                qv[b] = pv;
#endif
            }
            for (int a = 0; a < KA; ++a) {
                vec4 na = nodes[m * KA + a];
                float yu = cc.x + hu * na.x;
                float du = yu - x.x;
                float ndu = n.x * du + nz;
                float du2 = du * du;
                float pu = (oma * yu + alpha * x.x - px.x) * px.z;
#ifdef FILTER_LINEAR
                float qu = stratum_coord(pu, na.y * hu * abs(oma) * px.z);
#else
                float qu = pu;
#endif
                float wa = na.z * hu * hv;
                for (int b = 0; b < KA; ++b) {
                    float ndot = ndu + ndv[b];
#ifdef BAKE
                    if (ndot == 0.0) continue;
                    bool back = ndot < 0.0;
                    if (back) ndot = -ndot;
#if !defined(SHADOW_PER_SAMPLE)
                    // a term of an occluded side is 0 (the per-pixel shader skips its layer)
                    if ((back ? vis_b : vis) <= 0.0) continue;
#endif
#else
                    if (ndot <= 0.0) continue;
#endif
#ifdef FILTER_LINEAR
                    vec3 Lv = lookup_bilinear(L, vec2(qu, qv[b]), 0.0);
#else
                    vec3 Lv = lookup_nearest(L, vec2(qu, qv[b]), 0);
#endif
                    float r2 = du2 + dv2[b];
                    float geo = mix(gexact, dz / (r2 * r2), kind) * ndot * (wa * nodes[m * KA + b].z);
#ifdef BAKE
                    vec3 xs_n = back ? xs_b : xs;
#else
                    vec3 xs_n = xs;
#endif
#ifdef SHADOW_PER_SAMPLE
                    float vs = visibility(int(model_shadow[m].y) + (L - int(first)) * KA * KA + a * KA + b, xs_n, 0);
#elif defined(BAKE)
                    float vs = back ? vis_b : vis;
#else
                    float vs = vis;
#endif
#if defined(BAKE)
                    if (back) acc_b += Lv * (geo * vs); else acc += Lv * (geo * vs);
#elif defined(MATERIAL_DIFFUSE)
                    acc += Lv * (geo * vs);
#else
                    vec3 dvec = vec3(du, yv[b] - x.y, -dz);
                    acc += Lv * brdf(n, dvec * inversesqrt(r2), wo) * (geo * vs);
#endif
                }
            }
#else   // centre / footprint: a point light at c_ij
            float ndot = dot(n, cd);
#ifdef BAKE
            if (ndot == 0.0) continue;
            bool back = ndot < 0.0;         // the other side: its n·cd = −ndot, xs_b = xs
            if (back) ndot = -ndot;
#else
            if (ndot <= 0.0) continue;
#endif
            vec2 p = (cc + alpha * (x.xy - cc) - px.xy) * px.zw;     // s(c_ij) in texels
#ifdef LOOKUP_FOOTPRINT
            vec2 wf = model_info[m].w * abs(1.0 - alpha) * vec2(hu * px.z, hv * px.w);   // texels
            float wt = max(wf.x, wf.y);
            float lod = max(log2(max(wt, 1e-6)), 0.0);
#ifdef FILTER_LINEAR
            // footprint ≤ 1 texel: its exact box average (stratum_coord); wider: trilinear mip
            vec3 Lv = wt <= 1.0 ? lookup_bilinear(L, vec2(stratum_coord(p.x, wf.x), stratum_coord(p.y, wf.y)), 0.0)
                                : lookup_bilinear(L, p, lod);
#else
            vec3 Lv = lookup_nearest(L, p, int(floor(lod + 0.5)));
#endif
#else
#ifdef FILTER_LINEAR
            vec3 Lv = lookup_bilinear(L, p, 0.0);
#else
            vec3 Lv = lookup_nearest(L, p, 0);
#endif
#endif
            float r2 = dot(cd, cd);
            float r = sqrt(r2);
            float geo = hu * hv * (dz / r) * (ndot / r) / r2;
            float vs = visibility(L, xs, slot);
#if defined(BAKE)
            if (back) acc_b += Lv * (geo * vs); else acc += Lv * (geo * vs);
#elif defined(MATERIAL_DIFFUSE)
            acc += Lv * (geo * vs);
#else
            acc += Lv * brdf(n, cd / r, wo) * (geo * vs);
#endif
#endif
        }
    }
#ifdef MATERIAL_DIFFUSE
    return v_rgb * 0.318309886183791 * acc;
#else
    return acc;
#endif
}

void main() {
#ifdef BAKE
    vec2 uv = v_uv;
    if (v_kind < 0.5) {
        uv = clamp(uv, 0.0, 1.0);
    } else {
        uv = max(uv, 0.0);
        // beyond the hypotenuse: the nearest point of the edge u + v = 1 in (u, v)
        float over = uv.x + uv.y - 1.0;
        if (over > 0.0) {
            uv.x = clamp(uv.x - 0.5 * over, 0.0, 1.0);
            uv.y = 1.0 - uv.x;
        }
    }
    vec3 xw = v_p0 + uv.x * v_e1 + uv.y * v_e2;
    vec3 nw = normalize(v_n0 + uv.x * (v_n1 - v_n0) + uv.y * (v_n2 - v_n0));
    // diffuse: the radiance does not depend on the direction toward the viewer within a side
    frag = vec4(shade(xw, nw, nw), 1.0);
    frag_back = vec4(v_rgb * 0.318309886183791 * acc_b, 1.0);
#else
    vec3 xw = v_pos;
    vec3 wo_w = normalize(cam_pos - xw);
    vec3 nw = normalize(v_nrm);
    if (dot(nw, wo_w) < 0.0) nw = -nw;          // two-sided
#ifdef TONEMAP
    frag = vec4(display_encode(shade(xw, nw, wo_w)), 1.0);
#else
    frag = vec4(shade(xw, nw, wo_w), 1.0);
#endif
#endif
}
