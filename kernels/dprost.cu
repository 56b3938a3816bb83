// CUDA kernels of dprost's fused ops: the object grid, the first-hit projector from the pose, and the GM loss
// from the poses. Each does, in f64 and in the same order of operations, what the op's CPU kernel does
// (src/ops/*/cpu.rs), so that with contraction into fused multiply-adds turned off (nvcc -fmad=false) the two
// give the same numbers. Every kernel exists for f32 and f64 tensors (suffix _f32, _f64).

#include <stdint.h>

// A pose as the CPU kernels pack it: R row-major (9), then t (3).
#define POSE 12
// Numbers per ray in the projector's packed result: r, g, b, hit, depth index.
#define PACKED 5
// Per-ray and per-row terms of the GM loss: Σ‖e‖, U (3), N1 (9), N2 (9).
#define GM_TERMS 22
// Numbers per sample in the GM result: GM, then dGM/dR (9) and dGM/dt (3).
#define GM_PACKED 13
// Added under each square root of the GM loss.
#define DISTANCE_EPS 1e-12

// The terms of one pose every grid point needs: R, t, ‖t‖ and Rᵀt.
struct Terms {
    double r[9];
    double t[3];
    double dist;
    double t_obj[3];
};

// Rᵀv, summed from 0 in row order as the CPU kernels do.
__device__ void rotate_back(const double* r, const double* v, double* out) {
    out[0] = 0.0;
    out[1] = 0.0;
    out[2] = 0.0;
    for (int k = 0; k < 3; ++k) {
        for (int a = 0; a < 3; ++a) {
            out[a] += r[3 * k + a] * v[k];
        }
    }
}

template <typename T>
__device__ Terms load_terms(const T* pose) {
    Terms p;
    for (int i = 0; i < 9; ++i) p.r[i] = (double)pose[i];
    for (int i = 0; i < 3; ++i) p.t[i] = (double)pose[9 + i];
    p.dist = sqrt(p.t[0] * p.t[0] + p.t[1] * p.t[1] + p.t[2] * p.t[2]);
    rotate_back(p.r, p.t, p.t_obj);
    return p;
}

// The depth step s_n = 2n/N_z − 1.
__device__ double step(int n, int n_z) {
    return 2.0 * (double)n / (double)n_z - 1.0;
}

template <typename T>
__device__ void load_ray(const T* rays, int64_t i, double* d) {
    d[0] = (double)rays[3 * i];
    d[1] = (double)rays[3 * i + 1];
    d[2] = (double)rays[3 * i + 2];
}

// ---------------------------------------------------------------------------------------------------------
// Object grid: G = (‖t‖ + s_n)·Rᵀd − Rᵀt, one thread per grid point, so that consecutive threads write
// consecutive points and the stores coalesce. Each thread forms its ray's terms itself, with the same
// arithmetic as the CPU kernel forms them once per ray.

template <typename T>
__device__ void object_grid(const T* pose, const T* rays, T* out, int64_t points_n, int64_t hw, int n_z) {
    int64_t j = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (j >= points_n) return;
    int64_t i = j / n_z;
    int n = (int)(j % n_z);
    Terms p = load_terms(pose + (i / hw) * POSE);
    double d[3], rd[3];
    load_ray(rays, i, d);
    rotate_back(p.r, d, rd);
    double depth = p.dist + step(n, n_z);
    for (int a = 0; a < 3; ++a) {
        out[j * 3 + a] = (T)(depth * rd[a] - p.t_obj[a]);
    }
}

// ---------------------------------------------------------------------------------------------------------
// Projector: along each ray, nearest first, the first step whose trilinear mask is ≥ τ; its rgb, hit = 1 and
// the step index, or zeros and −1. `poses` holds per sample R (9), Rᵀt (3) and ‖t‖ (1), computed on the host
// exactly as the CPU kernel computes them.

#define POSE_TERMS 13

// The projector's convention flags: voxel i at −1 + 2i/(S − 1) instead of the cell centre; the hit is the
// sample maximising mask·(N_z − 1 − n) (the first of equals, where > 0) instead of the first with mask ≥ τ;
// grid points s_n·a + ‖t‖·a/‖a‖ on the given rays a instead of (‖t‖ + s_n)·a.
#define ALIGN_CORNERS 1
#define WEIGHTED_ARGMAX 2
#define GRID_RAYS 4

// The lower corner and fractional offset of a point along one axis, as the CPU kernel's floor.
__device__ void footprint_axis(double g, int size, int align, long long* lo, double* frac) {
    double half = (double)size / 2.0;
    double u = align ? (g + 1.0) / 2.0 * ((double)size - 1.0) : g * half + half - 0.5;
    if (u != u) {  // NaN: the CPU kernel's saturating cast gives 0.
        *lo = 0;
        *frac = u;
        return;
    }
    // Far outside the cube no corner is inside; clamping keeps the cast defined.
    if (u > 1e15) u = 1e15;
    if (u < -1e15) u = -1e15;
    long long truncated = (long long)u;
    long long f = truncated - (((double)truncated > u) ? 1 : 0);
    *lo = f;
    *frac = u - (double)f;
}

__device__ double axis_weight(double frac, int d) {
    return d == 0 ? 1.0 - frac : frac;
}

// The trilinear value of one S³ channel at the footprint (lo, frac), zero outside the cube.
template <typename T>
__device__ double sample(const T* channel, const long long* lo, const double* frac, int s) {
    double v = 0.0;
    for (int dz = 0; dz < 2; ++dz) {
        long long z = lo[2] + dz;
        if (z < 0 || z >= s) continue;
        double wz = axis_weight(frac[2], dz);
        for (int dy = 0; dy < 2; ++dy) {
            long long y = lo[1] + dy;
            if (y < 0 || y >= s) continue;
            double wy = axis_weight(frac[1], dy);
            for (int dx = 0; dx < 2; ++dx) {
                long long x = lo[0] + dx;
                if (x < 0 || x >= s) continue;
                double wx = axis_weight(frac[0], dx);
                int64_t offset = (z * s + y) * s + x;
                v += wx * wy * wz * (double)channel[offset];
            }
        }
    }
    return v;
}

template <typename T>
__device__ void project(const T* rgb, const T* mask, const T* rays, const double* poses, const uint32_t* ids,
                        T* out, int64_t rays_n, int64_t hw, int n_z, int s, double tau, int flags) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= rays_n) return;
    int64_t sample_i = i / hw;
    const double* p = poses + sample_i * POSE_TERMS;
    int64_t vol = ids[sample_i];
    int64_t voxels = (int64_t)s * s * s;
    const T* m = mask + vol * voxels;
    T* o = out + i * PACKED;
    for (int c = 0; c < PACKED; ++c) o[c] = (T)0.0;
    o[4] = (T)(-1.0);
    int align = flags & ALIGN_CORNERS, argmax = flags & WEIGHTED_ARGMAX, grid = flags & GRID_RAYS;
    double d[3], rd[3], rhat[3];
    load_ray(rays, i, d);
    rotate_back(p, d, rd);
    if (grid) {
        double norm = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        if (norm < 1e-12) norm = 1e-12;
        double u[3] = {d[0] / norm, d[1] / norm, d[2] / norm};
        rotate_back(p, u, rhat);
    }
    int hit = -1;
    long long hit_lo[3];
    double hit_frac[3], best = 0.0;
    for (int n = 0; n < n_z; ++n) {
        double st = step(n, n_z);
        long long lo[3];
        double frac[3];
        for (int a = 0; a < 3; ++a) {
            double g = grid ? st * rd[a] + p[12] * rhat[a] - p[9 + a] : (p[12] + st) * rd[a] - p[9 + a];
            footprint_axis(g, s, align, &lo[a], &frac[a]);
        }
        double v = sample(m, lo, frac, s);
        bool take;
        if (argmax) {
            double value = v * (double)(n_z - 1 - n);
            take = value > best;
            if (take) best = value;
        } else {
            take = v >= tau;
        }
        if (take) {
            hit = n;
            for (int a = 0; a < 3; ++a) {
                hit_lo[a] = lo[a];
                hit_frac[a] = frac[a];
            }
            if (!argmax) break;
        }
    }
    if (hit >= 0) {
        for (int c = 0; c < 3; ++c) {
            o[c] = (T)sample(rgb + (vol * 3 + c) * voxels, hit_lo, hit_frac, s);
        }
        o[3] = (T)1.0;
        o[4] = (T)(double)hit;
    }
}

// ---------------------------------------------------------------------------------------------------------
// GM loss from the poses, in three passes that keep the CPU kernel's order of summation: each ray's terms,
// each image row's sums over its rays in order, each GT candidate's sums over its rows in order and the
// result. Candidate c belongs to sample owner[c]: its prediction and rays are that sample's.

template <typename T>
__device__ void gm_rays(const T* pose, const T* pose_gt, const T* rays, const uint32_t* owner, double* terms,
                        int64_t rays_n, int64_t hw, int n_z) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= rays_n) return;
    int64_t cand = i / hw;
    int64_t b = owner[cand];
    Terms pred = load_terms(pose + b * POSE);
    Terms gt = load_terms(pose_gt + cand * POSE);
    double d[3], rd[3], rd_gt[3], a[3], c[3];
    load_ray(rays, b * hw + i % hw, d);
    rotate_back(pred.r, d, rd);
    rotate_back(gt.r, d, rd_gt);
    for (int k = 0; k < 3; ++k) {
        a[k] = rd[k] - rd_gt[k];
        c[k] = (pred.dist * rd[k] - pred.t_obj[k]) - (gt.dist * rd_gt[k] - gt.t_obj[k]);
    }
    double len = 0.0, s0 = 0.0, s1 = 0.0, s2 = 0.0;
    for (int n = 0; n < n_z; ++n) {
        double s = step(n, n_z);
        double e0 = c[0] + s * a[0], e1 = c[1] + s * a[1], e2 = c[2] + s * a[2];
        double norm = sqrt(e0 * e0 + e1 * e1 + e2 * e2 + DISTANCE_EPS);
        double inv = 1.0 / norm;
        len += norm;
        s0 += inv;
        s1 += s * inv;
        s2 += s * s * inv;
    }
    double* o = terms + i * GM_TERMS;
    o[0] = len;
    for (int j = 0; j < 3; ++j) {
        double u = c[j] * s0 + a[j] * s1;
        double su = c[j] * s1 + a[j] * s2;
        o[1 + j] = u;
        for (int k = 0; k < 3; ++k) {
            o[4 + 3 * k + j] = d[k] * u;
            o[13 + 3 * k + j] = d[k] * su;
        }
    }
}

// One thread per image row: the sums of its `w` rays' terms, in ray order.
extern "C" __global__ void gm_rows(const double* terms, double* rows, int64_t rows_n, int64_t w) {
    int64_t row = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (row >= rows_n) return;
    double acc[GM_TERMS];
    for (int k = 0; k < GM_TERMS; ++k) acc[k] = 0.0;
    for (int64_t x = 0; x < w; ++x) {
        const double* t = terms + (row * w + x) * GM_TERMS;
        for (int k = 0; k < GM_TERMS; ++k) acc[k] += t[k];
    }
    for (int k = 0; k < GM_TERMS; ++k) rows[row * GM_TERMS + k] = acc[k];
}

// One thread per GT candidate: the sums of its `h` rows, in row order, then GM and its pose gradient.
template <typename T>
__device__ void gm_finish(const T* pose, const uint32_t* owner, const double* rows, T* out, int64_t b_n,
                          int64_t h, double points) {
    int64_t b = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (b >= b_n) return;
    Terms pred = load_terms(pose + (int64_t)owner[b] * POSE);
    double s[GM_TERMS];
    for (int k = 0; k < GM_TERMS; ++k) s[k] = 0.0;
    for (int64_t r = 0; r < h; ++r) {
        const double* row = rows + (b * h + r) * GM_TERMS;
        for (int k = 0; k < GM_TERMS; ++k) s[k] += row[k];
    }
    const double* u = s + 1;
    const double* n1 = s + 4;
    const double* n2 = s + 13;
    T* o = out + b * GM_PACKED;
    o[0] = (T)(s[0] / points);
    for (int k = 0; k < 3; ++k) {
        for (int a = 0; a < 3; ++a) {
            o[1 + 3 * k + a] = (T)((pred.dist * n1[3 * k + a] + n2[3 * k + a] - pred.t[k] * u[a]) / points);
        }
    }
    // Rust's float sums start from −0.0.
    double inner = -0.0;
    for (int k = 0; k < 9; ++k) inner += pred.r[k] * n1[k];
    for (int k = 0; k < 3; ++k) {
        double ru = -0.0;
        for (int a = 0; a < 3; ++a) ru += pred.r[3 * k + a] * u[a];
        o[10 + k] = (T)((-ru + pred.t[k] / pred.dist * inner) / points);
    }
}

// ---------------------------------------------------------------------------------------------------------
// The entry points, one per dtype.

#define ENTRY_POINTS(T, SUFFIX)                                                                                  \
    extern "C" __global__ void object_grid_##SUFFIX(const T* pose, const T* rays, T* out, int64_t points_n,      \
                                                    int64_t hw, int n_z) {                                       \
        object_grid<T>(pose, rays, out, points_n, hw, n_z);                                                      \
    }                                                                                                            \
    extern "C" __global__ void project_##SUFFIX(const T* rgb, const T* mask, const T* rays, const double* poses, \
                                                const uint32_t* ids, T* out, int64_t rays_n, int64_t hw,         \
                                                int n_z, int s, double tau, int flags) {                         \
        project<T>(rgb, mask, rays, poses, ids, out, rays_n, hw, n_z, s, tau, flags);                            \
    }                                                                                                            \
    extern "C" __global__ void gm_rays_##SUFFIX(const T* pose, const T* pose_gt, const T* rays,                  \
                                                const uint32_t* owner, double* terms, int64_t rays_n,            \
                                                int64_t hw, int n_z) {                                           \
        gm_rays<T>(pose, pose_gt, rays, owner, terms, rays_n, hw, n_z);                                          \
    }                                                                                                            \
    extern "C" __global__ void gm_finish_##SUFFIX(const T* pose, const uint32_t* owner, const double* rows,      \
                                                  T* out, int64_t b_n, int64_t h, double points) {               \
        gm_finish<T>(pose, owner, rows, out, b_n, h, points);                                                    \
    }

ENTRY_POINTS(float, f32)
ENTRY_POINTS(double, f64)
