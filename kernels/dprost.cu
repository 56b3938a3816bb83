// CUDA kernels of dprost's fused ops: the object grid, the first-hit projector from the pose and the GM loss
// from the poses, then the network's convolution (around cuBLAS), ReLU, BatchNorm, max-pool and Adam update.
// Each does, in the same precision and order of operations, what the op's CPU kernel does (src/ops/*/cpu.rs,
// src/nn/*.rs), so that with contraction into fused multiply-adds turned off (nvcc -fmad=false) the two give
// the same numbers. Every kernel exists for f32 and f64 tensors (suffix _f32, _f64).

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
// BatchNorm's epsilon (PyTorch's).
#define BN_EPS 1e-5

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
// the step index, or zeros and −1. Each thread makes its sample's pose terms from the packed pose, as the CPU
// kernel makes them once a sample, so the poses never travel to the host.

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
__device__ void project(const T* rgb, const T* mask, const T* rays, const T* pose, const uint32_t* ids, T* out,
                        int64_t rays_n, int64_t hw, int n_z, int s, double tau, int flags) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= rays_n) return;
    int64_t sample_i = i / hw;
    Terms p = load_terms(pose + sample_i * POSE);
    int64_t vol = ids[sample_i];
    int64_t voxels = (int64_t)s * s * s;
    const T* m = mask + vol * voxels;
    T* o = out + i * PACKED;
    for (int c = 0; c < PACKED; ++c) o[c] = (T)0.0;
    o[4] = (T)(-1.0);
    int align = flags & ALIGN_CORNERS, argmax = flags & WEIGHTED_ARGMAX, grid = flags & GRID_RAYS;
    double d[3], rd[3], rhat[3];
    load_ray(rays, i, d);
    rotate_back(p.r, d, rd);
    if (grid) {
        double norm = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        if (norm < 1e-12) norm = 1e-12;
        double u[3] = {d[0] / norm, d[1] / norm, d[2] / norm};
        rotate_back(p.r, u, rhat);
    }
    int hit = -1;
    long long hit_lo[3];
    double hit_frac[3], best = 0.0;
    for (int n = 0; n < n_z; ++n) {
        double st = step(n, n_z);
        long long lo[3];
        double frac[3];
        for (int a = 0; a < 3; ++a) {
            double g = grid ? st * rd[a] + p.dist * rhat[a] - p.t_obj[a] : (p.dist + st) * rd[a] - p.t_obj[a];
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
// GM loss from the poses, in four passes that keep the CPU kernel's order of summation: each ray's terms,
// each image row's sums over its rays in order, each GT candidate's sums over its rows in order, and from
// those the result. Candidate c belongs to sample owner[c]: its prediction and rays are that sample's. A pass's
// terms are stored term by term, and within a term column by column (ray x of row `row` at x·rows_n + row), so
// that the threads of a warp, which take consecutive rows, write and read consecutive addresses.

// One thread per ray, rays in column-major order: thread i is ray x = i / rows_n of image row i % rows_n.
template <typename T>
__device__ void gm_rays(const T* pose, const T* pose_gt, const T* rays, const uint32_t* owner, double* terms,
                        int64_t rays_n, int64_t hw, int64_t w, int n_z) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= rays_n) return;
    int64_t rows_n = rays_n / w;
    int64_t ray = (i % rows_n) * w + i / rows_n;
    int64_t cand = ray / hw;
    int64_t b = owner[cand];
    Terms pred = load_terms(pose + b * POSE);
    Terms gt = load_terms(pose_gt + cand * POSE);
    double d[3], rd[3], rd_gt[3], a[3], c[3];
    load_ray(rays, b * hw + ray % hw, d);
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
    double* o = terms + i;
    o[0] = len;
    for (int j = 0; j < 3; ++j) {
        double u = c[j] * s0 + a[j] * s1;
        double su = c[j] * s1 + a[j] * s2;
        o[(1 + j) * rays_n] = u;
        for (int k = 0; k < 3; ++k) {
            o[(4 + 3 * k + j) * rays_n] = d[k] * u;
            o[(13 + 3 * k + j) * rays_n] = d[k] * su;
        }
    }
}

// The sum of `n` values `stride` apart from `from`, in order from 0.0.
__device__ double strided_sum(const double* from, int64_t n, int64_t stride) {
    double acc = 0.0;
#pragma unroll 8
    for (int64_t j = 0; j < n; ++j) acc += from[j * stride];
    return acc;
}

// One thread per image row and term (thread t: term t / rows_n of row t % rows_n): the sum of the term over
// the row's `w` rays, in ray order, into rows [rows_n, GM_TERMS].
extern "C" __global__ void gm_rows(const double* terms, double* rows, int64_t rows_n, int64_t w) {
    int64_t t = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (t >= rows_n * GM_TERMS) return;
    int64_t k = t / rows_n, row = t % rows_n;
    rows[row * GM_TERMS + k] = strided_sum(terms + k * rows_n * w + row, w, rows_n);
}

// One thread per GT candidate and term (thread t: term t % GM_TERMS of candidate t / GM_TERMS): the sum of
// the term over the candidate's `h` rows, in row order, into sums [b_n, GM_TERMS].
extern "C" __global__ void gm_candidates(const double* rows, double* sums, int64_t b_n, int64_t h) {
    int64_t t = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (t >= b_n * GM_TERMS) return;
    int64_t b = t / GM_TERMS, k = t % GM_TERMS;
    sums[t] = strided_sum(rows + b * h * GM_TERMS + k, h, GM_TERMS);
}

// One thread per GT candidate: GM and its pose gradient from the candidate's sums.
template <typename T>
__device__ void gm_finish(const T* pose, const uint32_t* owner, const double* sums, T* out, int64_t b_n,
                          double points) {
    int64_t b = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (b >= b_n) return;
    Terms pred = load_terms(pose + (int64_t)owner[b] * POSE);
    const double* s = sums + b * GM_TERMS;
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
// The network's layers on contiguous [B, C, H·W] tensors (src/nn/activation.rs, src/nn/batch_norm.rs): ReLU
// and its gradient, and BatchNorm's statistics, normalisation (with the residual and the ReLU that follow it
// in a ResNet) and gradients. A per-channel sum is taken as the CPU takes it: each plane's sum over 8 lanes
// (a thread per lane and one for the remainder), then the planes' sums in order (one thread per channel).

// Term f of value i: `which` 0 → x − shift, 1 → (x − shift)², 2 → y, 3 → y·(x − shift).
template <typename T>
__device__ double term(const T* x, const T* y, int64_t i, double shift, int which) {
    double xv = (double)x[i];
    switch (which) {
        case 0: return xv - shift;
        case 1: return (xv - shift) * (xv - shift);
        case 2: return (double)y[i];
        default: return (double)y[i] * (xv - shift);
    }
}

// Σ f over a plane of `hw` values as the CPU's pair_sum: 8 lanes in f64, then the lanes and the remainder. The
// kernels take it in PLANE_PARTS parts, a thread each, which plane_total then adds up.
#define LANES 8
#define PLANE_PARTS (LANES + 1)

// Part `part` of Σ f over a plane: lane `part` (values part, part + 8, … of the full lanes, in order) for
// part < LANES, the remainder for part LANES.
template <typename T>
__device__ double plane_part(const T* x, const T* y, int64_t hw, double shift, int which, int part) {
    int64_t full = hw - hw % LANES;
    if (part == LANES) {
        double tail = -0.0;
        for (int64_t i = full; i < hw; ++i) tail += term(x, y, i, shift, which);
        return tail;
    }
    double acc = 0.0;
    for (int64_t i = part; i < full; i += LANES) acc += term(x, y, i, shift, which);
    return acc;
}

// A plane's Σ f from its PLANE_PARTS parts: the lanes in order, then the remainder.
__device__ double plane_total(const double* parts) {
    double total = -0.0;
#pragma unroll
    for (int j = 0; j < LANES; ++j) total += parts[j];
    return total + parts[LANES];
}

template <typename T>
__device__ void relu(const T* x, T* y, int64_t n) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    y[i] = x[i] > (T)0.0 ? x[i] : (T)0.0;
}

template <typename T>
__device__ void relu_grad(const T* y, const T* g, T* out, int64_t n) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    out[i] = y[i] > (T)0.0 ? g[i] : (T)0.0;
}

// One thread per part of plane p = n·C + ch (thread t: part t % PLANE_PARTS of plane t / PLANE_PARTS): its
// parts of Σ (x − shift) and Σ (x − shift)², shift the channel's first value, into partial [planes_n, 2,
// PLANE_PARTS].
template <typename T>
__device__ void bn_plane_stats(const T* x, double* partial, int64_t planes_n, int64_t c, int64_t hw) {
    int64_t t = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (t >= planes_n * PLANE_PARTS) return;
    int64_t p = t / PLANE_PARTS;
    int part = (int)(t % PLANE_PARTS);
    double shift = (double)x[(p % c) * hw];
    partial[2 * p * PLANE_PARTS + part] = plane_part<T>(x + p * hw, x + p * hw, hw, shift, 0, part);
    partial[(2 * p + 1) * PLANE_PARTS + part] = plane_part<T>(x + p * hw, x + p * hw, hw, shift, 1, part);
}

// One thread per channel: weight, bias, mean and biased variance → out [4, C] (the constants bn_tail reads).
template <typename T>
__device__ void bn_channel_stats(const T* x, const double* partial, const T* weight, const T* bias, T* out,
                                 int64_t b, int64_t c, int64_t hw) {
    int64_t ch = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (ch >= c) return;
    double shift = (double)x[ch * hw];
    double s = 0.0, ss = 0.0;
    for (int64_t n = 0; n < b; ++n) {
        s += plane_total(partial + 2 * (n * c + ch) * PLANE_PARTS);
        ss += plane_total(partial + (2 * (n * c + ch) + 1) * PLANE_PARTS);
    }
    double count = (double)(b * hw);
    double mean = s / count;
    out[ch] = weight[ch];
    out[c + ch] = bias[ch];
    out[2 * c + ch] = (T)(shift + mean);
    out[3 * c + ch] = (T)fmax(ss / count - mean * mean, 0.0);
}

// One thread per channel: weight, bias and the running mean and variance → out [4, C], the constants bn_tail
// reads in evaluation.
template <typename T>
__device__ void bn_running_constants(const T* weight, const T* bias, const T* mean, const T* var, T* out,
                                     int64_t c) {
    int64_t ch = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (ch >= c) return;
    out[ch] = weight[ch];
    out[c + ch] = bias[ch];
    out[2 * c + ch] = mean[ch];
    out[3 * c + ch] = var[ch];
}

// The channel's constants from aux [weight; bias; mean; var; …] as [k, C].
struct Channel {
    double weight, mean, inv, shift;
};

template <typename T>
__device__ Channel read_channel(const T* aux, int64_t c, int64_t ch) {
    Channel k;
    k.weight = (double)aux[ch];
    double bias = (double)aux[c + ch];
    k.mean = (double)aux[2 * c + ch];
    double var = (double)aux[3 * c + ch];
    k.inv = 1.0 / sqrt(var + BN_EPS);
    k.shift = bias - k.mean * k.inv * k.weight;
    return k;
}

// A running statistic r [C] moved in place towards row `row` of the batch constants [4, C], scaled by `scale`
// (1 for the mean, n/(n − 1) for the variance): r·keep + (s·scale)·take, each product rounded, as the CPU
// rounds it.
template <typename T>
__device__ void bn_running(T* r, const T* stats, int64_t c, int row, double scale, double keep, double take) {
    int64_t ch = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (ch >= c) return;
    r[ch] = r[ch] * (T)keep + (stats[row * c + ch] * (T)scale) * (T)take;
}

// bn(x), plus the residual r when `residual`, then a ReLU when `relu`; one thread per value.
template <typename T>
__device__ void bn_tail(const T* x, const T* aux, const T* r, T* y, int64_t n, int64_t c, int64_t hw, int residual,
                        int relu) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    Channel k = read_channel(aux, c, (i / hw) % c);
    T scale = (T)(k.inv * k.weight), shift = (T)k.shift;
    T d = x[i] * scale + shift;
    if (residual) d = d + r[i];
    if (relu) d = d > (T)0.0 ? d : (T)0.0;
    y[i] = d;
}

// One thread per part of a plane, as bn_plane_stats: its parts of Σ dy and Σ dy·(x − mean).
template <typename T>
__device__ void bn_plane_sums(const T* x, const T* dy, const T* aux, double* partial, int64_t planes_n, int64_t c,
                              int64_t hw) {
    int64_t t = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (t >= planes_n * PLANE_PARTS) return;
    int64_t p = t / PLANE_PARTS;
    int part = (int)(t % PLANE_PARTS);
    double mean = (double)aux[2 * c + p % c];
    partial[2 * p * PLANE_PARTS + part] = plane_part<T>(dy + p * hw, dy + p * hw, hw, 0.0, 2, part);
    partial[(2 * p + 1) * PLANE_PARTS + part] = plane_part<T>(x + p * hw, dy + p * hw, hw, mean, 3, part);
}

// One thread per channel: aux [4, C] followed by Σdy·x̂, Σdy and two rows of zeros → out [8, C], whose rows 0–5
// bn_input_grad reads and whose rows 4–7 are the gradient of aux (weight, bias; none for the statistics).
template <typename T>
__device__ void bn_channel_sums(const T* aux, const double* partial, T* out, int64_t b, int64_t c) {
    int64_t ch = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (ch >= c) return;
    Channel k = read_channel(aux, c, ch);
    double s = 0.0, sx = 0.0;
    for (int64_t n = 0; n < b; ++n) {
        s += plane_total(partial + 2 * (n * c + ch) * PLANE_PARTS);
        sx += plane_total(partial + (2 * (n * c + ch) + 1) * PLANE_PARTS);
    }
    for (int row = 0; row < 4; ++row) out[row * c + ch] = aux[row * c + ch];
    out[4 * c + ch] = (T)(sx * k.inv);
    out[5 * c + ch] = (T)s;
    out[6 * c + ch] = (T)0.0;
    out[7 * c + ch] = (T)0.0;
}

// The input gradient from aux [weight; bias; mean; var; Σdy·x̂; Σdy; …] as [6 or more, C]: with batch statistics
// w·inv·(dy − Σdy/N − x̂·Σdy·x̂/N), with running ones w·inv·dy.
template <typename T>
__device__ void bn_input_grad(const T* x, const T* dy, const T* aux, T* dx, int64_t n, int64_t b, int64_t c,
                              int64_t hw, int batch_stats) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    int64_t ch = (i / hw) % c;
    Channel k = read_channel(aux, c, ch);
    double scale = k.weight * k.inv;
    if (batch_stats) {
        double count = (double)(b * hw);
        double s = (double)aux[5 * c + ch], sx = (double)aux[4 * c + ch];
        double xhat = ((double)x[i] - k.mean) * k.inv;
        dx[i] = (T)(scale * ((double)dy[i] - s / count - xhat * sx / count));
    } else {
        dx[i] = dy[i] * (T)scale;
    }
}

// The window geometry of a convolution or a max-pool (src/nn/kernel_geometry.rs): `b` images of `c` planes of
// `h`×`w`, a `kh`×`kw` window at `stride` with `pad` (zeros, or nothing for the pool) on each side, `ho`×`wo`
// outputs.
struct Window {
    int b, c, h, w, kh, kw, stride, pad, ho, wo;
};

// Max-pooling (src/nn/pool.rs): the first maximum of each window in row-major order (a NaN replaces it), the
// window clipped to the image; the input gradient sums, in output order, the gradients of the outputs whose
// first maximum the value is.

// The flat index within its plane of the first maximum of output (oy, ox), or −1 for a window off the image.
template <typename T>
__device__ int window_argmax(const T* plane, Window g, int oy, int ox, T* value) {
    int y0 = oy * g.stride - g.pad, x0 = ox * g.stride - g.pad;
    int y1 = y0 + g.kh < g.h ? y0 + g.kh : g.h, x1 = x0 + g.kw < g.w ? x0 + g.kw : g.w;
    if (y0 < 0) y0 = 0;
    if (x0 < 0) x0 = 0;
    int at = -1;
    T best = (T)0.0;
    for (int iy = y0; iy < y1; ++iy) {
        for (int ix = x0; ix < x1; ++ix) {
            T v = plane[iy * g.w + ix];
            if (at < 0 || v > best || v != v) {
                at = iy * g.w + ix;
                best = v;
            }
        }
    }
    *value = best;
    return at;
}

// One thread per output value.
template <typename T>
__device__ void max_pool(const T* x, T* out, int64_t cells_n, Window g) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= cells_n) return;
    int64_t l = (int64_t)g.ho * g.wo, p = i / l;
    int cell = (int)(i % l);
    T v;
    out[i] = window_argmax(x + p * g.h * g.w, g, cell / g.wo, cell % g.wo, &v) >= 0 ? v : (T)(-INFINITY);
}

// One thread per input value: the outputs whose windows hold it, in order.
template <typename T>
__device__ void max_pool_grad(const T* x, const T* gy, T* gx, int64_t inputs_n, Window g) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= inputs_n) return;
    int64_t hw = (int64_t)g.h * g.w, p = i / hw;
    int at = (int)(i % hw), iy = at / g.w, ix = at % g.w;
    int oy0 = iy + g.pad >= g.kh ? (iy + g.pad - g.kh) / g.stride + 1 : 0;
    int ox0 = ix + g.pad >= g.kw ? (ix + g.pad - g.kw) / g.stride + 1 : 0;
    int oy1 = (iy + g.pad) / g.stride < g.ho - 1 ? (iy + g.pad) / g.stride : g.ho - 1;
    int ox1 = (ix + g.pad) / g.stride < g.wo - 1 ? (ix + g.pad) / g.stride : g.wo - 1;
    const T* plane = x + p * hw;
    const T* grad = gy + p * g.ho * g.wo;
    T acc = (T)0.0, v;
    for (int oy = oy0; oy <= oy1; ++oy) {
        for (int ox = ox0; ox <= ox1; ++ox) {
            if (window_argmax(plane, g, oy, ox, &v) == at) acc += grad[oy * g.wo + ox];
        }
    }
    gx[i] = acc;
}

// The convolution's data movement around its cuBLAS GEMMs (src/nn/conv.rs): the column matrix
// cols [C·kh·kw, B·L] of the input (L = Ho·Wo; row (c, i, j), column (b, oy, ox); zero in the padding), its
// adjoint col2im, which sums for each input value the columns that read it in kernel order (i, j) as the CPU
// does, and the output gradient's channel-major copy [O, B·L] of [B, O, L].

// One thread per element of cols.
template <typename T>
__device__ void im2col(const T* x, T* cols, int64_t total, Window g) {
    int64_t idx = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (idx >= total) return;
    int64_t l = (int64_t)g.ho * g.wo, n = g.b * l;
    int64_t row = idx / n, col = idx % n;
    int c = (int)(row / (g.kh * g.kw)), i = (int)((row / g.kw) % g.kh), j = (int)(row % g.kw);
    int64_t b = col / l;
    int pix = (int)(col % l), oy = pix / g.wo, ox = pix % g.wo;
    int iy = oy * g.stride + i - g.pad, ix = ox * g.stride + j - g.pad;
    bool inside = iy >= 0 && iy < g.h && ix >= 0 && ix < g.w;
    cols[idx] = inside ? x[((b * g.c + c) * g.h + iy) * g.w + ix] : (T)0.0;
}

// One thread per input value: the sum over the kernel positions (i, j), in order, of the column that read it.
template <typename T>
__device__ void col2im(const T* cols, T* x, int64_t total, Window g) {
    int64_t idx = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (idx >= total) return;
    int64_t l = (int64_t)g.ho * g.wo, n = g.b * l;
    int ix = (int)(idx % g.w), iy = (int)((idx / g.w) % g.h);
    int64_t bc = idx / ((int64_t)g.h * g.w);
    int c = (int)(bc % g.c);
    int64_t b = bc / g.c;
    T acc = (T)0.0;
    for (int i = 0; i < g.kh; ++i) {
        int ny = iy + g.pad - i;
        if (ny < 0 || ny % g.stride != 0 || ny / g.stride >= g.ho) continue;
        for (int j = 0; j < g.kw; ++j) {
            int nx = ix + g.pad - j;
            if (nx < 0 || nx % g.stride != 0 || nx / g.stride >= g.wo) continue;
            int64_t row = ((int64_t)c * g.kh + i) * g.kw + j;
            acc += cols[row * n + b * l + (ny / g.stride) * g.wo + nx / g.stride];
        }
    }
    x[idx] = acc;
}

// One thread per element of the copy: [B, O, L] → [O, B·L].
template <typename T>
__device__ void to_channel_major(const T* src, T* dst, int64_t total, int64_t b, int64_t o, int64_t l) {
    int64_t idx = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (idx >= total) return;
    int64_t oo = idx / (b * l), rest = idx % (b * l);
    dst[idx] = src[((rest / l) * o + oo) * l + rest % l];
}

// ---------------------------------------------------------------------------------------------------------
// Adam (torch.optim.Adam, no weight decay), one thread per parameter value, in the parameter's precision as
// the CPU update: k = (β1, β2, lr / (1 − β1^t), sqrt(1 − β2^t), eps). A thread that reads a gradient or writes
// a parameter that is NaN or infinite sets bit 1 or bit 2 of `bad`.

#define ADAM_BAD_GRADIENT 1u
#define ADAM_BAD_PARAMETER 2u

template <typename T>
__device__ void adam(T* p, const T* g, T* m, T* v, int64_t n, double b1d, double b2d, double step_size_d,
                     double bc2_sqrt_d, double eps_d, uint32_t* bad) {
    int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    T b1 = (T)b1d, b2 = (T)b2d, step_size = (T)step_size_d, bc2_sqrt = (T)bc2_sqrt_d, eps = (T)eps_d;
    T one = (T)1.0;
    T gi = g[i];
    T mi = m[i] + (gi - m[i]) * (one - b1);
    T vi = v[i] * b2 + (one - b2) * gi * gi;
    T pi = p[i] - step_size * (mi / (sqrt(vi) / bc2_sqrt + eps));
    m[i] = mi;
    v[i] = vi;
    p[i] = pi;
    uint32_t flags =
        (isfinite((double)gi) ? 0u : ADAM_BAD_GRADIENT) | (isfinite((double)pi) ? 0u : ADAM_BAD_PARAMETER);
    if (flags) atomicOr(bad, flags);
}

// ---------------------------------------------------------------------------------------------------------
// The entry points, one per dtype.

#define ENTRY_POINTS(T, SUFFIX)                                                                                  \
    extern "C" __global__ void object_grid_##SUFFIX(const T* pose, const T* rays, T* out, int64_t points_n,      \
                                                    int64_t hw, int n_z) {                                       \
        object_grid<T>(pose, rays, out, points_n, hw, n_z);                                                      \
    }                                                                                                            \
    extern "C" __global__ void project_##SUFFIX(const T* rgb, const T* mask, const T* rays, const T* pose,      \
                                                const uint32_t* ids, T* out, int64_t rays_n, int64_t hw,         \
                                                int n_z, int s, double tau, int flags) {                         \
        project<T>(rgb, mask, rays, pose, ids, out, rays_n, hw, n_z, s, tau, flags);                             \
    }                                                                                                            \
    extern "C" __global__ void gm_rays_##SUFFIX(const T* pose, const T* pose_gt, const T* rays,                  \
                                                const uint32_t* owner, double* terms, int64_t rays_n,            \
                                                int64_t hw, int64_t w, int n_z) {                                \
        gm_rays<T>(pose, pose_gt, rays, owner, terms, rays_n, hw, w, n_z);                                       \
    }                                                                                                            \
    extern "C" __global__ void gm_finish_##SUFFIX(const T* pose, const uint32_t* owner, const double* sums,      \
                                                  T* out, int64_t b_n, double points) {                          \
        gm_finish<T>(pose, owner, sums, out, b_n, points);                                                       \
    }                                                                                                            \
    extern "C" __global__ void adam_##SUFFIX(T* p, const T* g, T* m, T* v, int64_t n, double b1, double b2,     \
                                             double step_size, double bc2_sqrt, double eps, uint32_t* bad) {     \
        adam<T>(p, g, m, v, n, b1, b2, step_size, bc2_sqrt, eps, bad);                                           \
    }                                                                                                            \
    extern "C" __global__ void relu_##SUFFIX(const T* x, T* y, int64_t n) { relu<T>(x, y, n); }                  \
    extern "C" __global__ void relu_grad_##SUFFIX(const T* y, const T* g, T* out, int64_t n) {                  \
        relu_grad<T>(y, g, out, n);                                                                              \
    }                                                                                                            \
    extern "C" __global__ void bn_plane_stats_##SUFFIX(const T* x, double* partial, int64_t planes_n, int64_t c, \
                                                       int64_t hw) {                                             \
        bn_plane_stats<T>(x, partial, planes_n, c, hw);                                                          \
    }                                                                                                            \
    extern "C" __global__ void bn_channel_stats_##SUFFIX(const T* x, const double* partial, const T* weight,     \
                                                         const T* bias, T* out, int64_t b, int64_t c,            \
                                                         int64_t hw) {                                           \
        bn_channel_stats<T>(x, partial, weight, bias, out, b, c, hw);                                            \
    }                                                                                                            \
    extern "C" __global__ void bn_running_constants_##SUFFIX(const T* weight, const T* bias, const T* mean,      \
                                                             const T* var, T* out, int64_t c) {                  \
        bn_running_constants<T>(weight, bias, mean, var, out, c);                                                \
    }                                                                                                            \
    extern "C" __global__ void bn_tail_##SUFFIX(const T* x, const T* aux, const T* r, T* y, int64_t n,           \
                                                int64_t c, int64_t hw, int residual, int relu) {                 \
        bn_tail<T>(x, aux, r, y, n, c, hw, residual, relu);                                                      \
    }                                                                                                            \
    extern "C" __global__ void bn_running_##SUFFIX(T* r, const T* stats, int64_t c, int row, double scale,       \
                                                   double keep, double take) {                                   \
        bn_running<T>(r, stats, c, row, scale, keep, take);                                                      \
    }                                                                                                            \
    extern "C" __global__ void bn_plane_sums_##SUFFIX(const T* x, const T* dy, const T* aux, double* partial,    \
                                                      int64_t planes_n, int64_t c, int64_t hw) {                 \
        bn_plane_sums<T>(x, dy, aux, partial, planes_n, c, hw);                                                  \
    }                                                                                                            \
    extern "C" __global__ void bn_channel_sums_##SUFFIX(const T* aux, const double* partial, T* out, int64_t b,  \
                                                        int64_t c) {                                             \
        bn_channel_sums<T>(aux, partial, out, b, c);                                                             \
    }                                                                                                            \
    extern "C" __global__ void bn_input_grad_##SUFFIX(const T* x, const T* dy, const T* aux, T* dx, int64_t n,   \
                                                      int64_t b, int64_t c, int64_t hw, int batch_stats) {       \
        bn_input_grad<T>(x, dy, aux, dx, n, b, c, hw, batch_stats);                                              \
    }                                                                                                            \
    extern "C" __global__ void max_pool_##SUFFIX(const T* x, T* out, int64_t cells_n, Window g) {                  \
        max_pool<T>(x, out, cells_n, g);                                                                         \
    }                                                                                                            \
    extern "C" __global__ void max_pool_grad_##SUFFIX(const T* x, const T* gy, T* gx, int64_t inputs_n, Window g) { \
        max_pool_grad<T>(x, gy, gx, inputs_n, g);                                                                \
    }                                                                                                            \
    extern "C" __global__ void im2col_##SUFFIX(const T* x, T* cols, int64_t total, Window g) {                     \
        im2col<T>(x, cols, total, g);                                                                            \
    }                                                                                                            \
    extern "C" __global__ void col2im_##SUFFIX(const T* cols, T* x, int64_t total, Window g) {                     \
        col2im<T>(cols, x, total, g);                                                                            \
    }                                                                                                            \
    extern "C" __global__ void to_channel_major_##SUFFIX(const T* src, T* dst, int64_t total, int64_t b,         \
                                                         int64_t o, int64_t l) {                                 \
        to_channel_major<T>(src, dst, total, b, o, l);                                                           \
    }

ENTRY_POINTS(float, f32)
ENTRY_POINTS(double, f64)
