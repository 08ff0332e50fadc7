/*
 * The one-volume SGM + winner-takes-all of sgm_one_volume.c on 16-bit integers (the classic SGM layout): the same
 * passes, index map and penalty rules, with the costs quantised to q = round((c - offset) * scale) in [0, qmax]
 * and the penalties to round(scale * P2) / round(scale * k * P2) for the three gradient cases (sgm_common.h).
 * Path states are int16 (a vector of 32 lanes with AVX-512 BW, 16 with AVX2; the loops are vectorised by
 * -march=native), the two vertical paths are stored as their uint16 sum in the work volume, and each row's four
 * paths are summed in int32 before the arg-min (first minimum). The caller picks scale so that a path value,
 * at most qmax + max P2 + max P1, fits an int16 and two of them a uint16. On integer costs with integer
 * penalties and scale 1 every value equals the float32 kernel's exactly (the tests compare them bit for bit).
 *
 * With write_back the view's post-SGM volume is stored over the work volume as 0.25 * (sum - min_d sum) / scale
 * in the storage type (float16 or float32): the float kernel's values shifted by their per-pixel minimum, which
 * changes neither the arg-min nor the sub-pixel parabola. The uint16 vertical sums of element i sit at the
 * storage element i (its first two bytes), so a row's write-back only overwrites that row's sums.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "one_volume_view.h"
#include "sgm_common.h"
#include "team.h"

#define XCHUNK 32 /* columns per block of the horizontal pass's transposes */

typedef struct {
    volume_view g; /* the volume and its view (one_volume_view.h) */
    float offset, scale;
    int qmax;
} view16;

typedef struct {
    float tau;
    int16_t p2[3];     /* quantised P2 for the cases: both below tau, otherwise, both above */
    int16_t p1h[3];    /* ratio * P2: horizontal paths (and the plain transition of the vertical ones) */
    int16_t p1v[3];    /* ratio / alpha1 * P2: the alpha1 transition of the vertical paths */
    int16_t sentinel;  /* INT16_MAX - max P1: the state beyond the first and last disparity, above every real
                          candidate (the caller keeps qmax + max P2 + max P1 <= INT16_MAX) and never overflowing */
} penalties16;

/* 0: gradient below tau, 2: above, 1: equal (the cases of p2_of in sgm_common.h) */
static inline int16_t grad_class(float g, float tau) { return g < tau ? 0 : (g > tau ? 2 : 1); }

/* The quantised penalty of table t for reference class c1 and other-image class c2, branch-free. */
static inline int16_t pen_of(const int16_t *t, int16_t c1, int16_t c2) {
    int16_t both_below = (int16_t)((c1 == 0) & (c2 == 0)), both_above = (int16_t)((c1 == 2) & (c2 == 2));
    return both_below ? t[0] : (both_above ? t[2] : t[1]);
}

static inline int16_t quantise(float c, const view16 *v) {
    float q = (c - v->offset) * v->scale + 0.5f;
    q = q < 0.0f ? 0.0f : q;
    q = q > (float)v->qmax ? (float)v->qmax : q;
    return (int16_t)q; /* truncation of a non-negative value: round half up */
}

/* Columns x0 .. x0 + nx - 1 of the view's plane d, row y (load_view_row of one_volume_view.h), quantised; tmp
 * holds nx floats. */
static void load_view_row16(int16_t *restrict dst, float *restrict tmp, const view16 *v, size_t base, int d, int y,
                            int x0, int nx) {
    load_view_row(tmp, &v->g, base, d, y, x0, nx);
#pragma omp simd
    for (int j = 0; j < nx; ++j) dst[j] = quantise(tmp[j], v);
}

/* ----------------------------------------------------------------------------------------- vertical paths */
static inline uint16_t *acc16(const view16 *v) { return (uint16_t *)v->g.acc; }
/* uint16 slot of storage element i */
static inline size_t slot(const view16 *v, size_t i) { return v->g.is_half ? i : 2 * i; }

static void vertical_tile16(const view16 *v, size_t base, const float *ref, const float *other,
                            const penalties16 *pen, int x0, int nx, void *work) {
    const int n_disp = v->g.n_disp, height = v->g.height, width = v->g.width, direction = v->g.direction;
    const size_t plane = (size_t)height * width;
    /* work: prev, cur ((D + 2) * TILE int16 each, a sentinel row on each side), src (D * TILE) | low, c1 (TILE) |
     * gradient classes (TILE + 2D) | tmp (TILE floats) */
    int16_t *prev = (int16_t *)work + TILE, *cur = prev + (n_disp + 2) * TILE, *src = cur + (n_disp + 1) * TILE;
    for (int j = 0; j < TILE; ++j)
        prev[j - TILE] = prev[n_disp * TILE + j] = cur[j - TILE] = cur[n_disp * TILE + j] = pen->sentinel;
    int16_t *low = src + n_disp * TILE, *c1 = low + TILE, *gcls = c1 + TILE;
    float *tmp = (float *)(gcls + TILE + 2 * n_disp + 32);
    const int lo_m = x0 - n_disp, n_m = nx + 2 * n_disp;
    uint16_t *out = acc16(v);
    for (int pass = 0; pass < 2; ++pass) {
        /* top->bottom: d-1 -> d uses P1 / alpha1; bottom->top: d+1 -> d does. */
        const int16_t *k_lo = pass == 0 ? pen->p1v : pen->p1h, *k_hi = pass == 0 ? pen->p1h : pen->p1v;
        int start = pass == 0 ? 0 : height - 1, step = pass == 0 ? 1 : -1;
        for (int d = 0; d < n_disp; ++d) {
            load_view_row16(prev + d * TILE, tmp, v, base, d, start, x0, nx);
            size_t at = base + d * plane + (size_t)start * width + x0;
            for (int j = 0; j < nx; ++j) {
                uint16_t *o = out + slot(v, at + j);
                *o = (uint16_t)(pass == 0 ? prev[d * TILE + j] : *o + prev[d * TILE + j]);
            }
        }
        for (int i = 1; i < height; ++i) {
            int y = start + i * step;
            int e = pass == 0 ? y : y + 1; /* edge joining rows e - 1 and e */
            const float *r1 = ref + (size_t)e * width + x0, *r0 = ref + (size_t)(e - 1) * width + x0;
            const float *o1 = other + (size_t)e * width, *o0 = other + (size_t)(e - 1) * width;
            for (int j = 0; j < nx; ++j) c1[j] = grad_class(fabsf(r1[j] - r0[j]), pen->tau);
            for (int k = 0; k < n_m; ++k) {
                int m = lo_m + k;
                gcls[k] = grad_class((m >= 0 && m < width) ? fabsf(o1[m] - o0[m]) : OUT_OF_BOUNDS_GRADIENT,
                                     pen->tau);
            }
            for (int j = 0; j < nx; ++j) low[j] = INT16_MAX;
            for (int d = 0; d < n_disp; ++d) {
                const int16_t *pv = prev + d * TILE;
#pragma omp simd
                for (int j = 0; j < TILE; ++j) low[j] = pv[j] < low[j] ? pv[j] : low[j];
            }
            for (int d = 0; d < n_disp; ++d) load_view_row16(src + d * TILE, tmp, v, base, d, y, x0, nx);
            for (int d = 0; d < n_disp; ++d) {
                const int16_t *pv = prev + d * TILE, *s = src + d * TILE;
                const int16_t *g = gcls + n_disp + d * direction; /* column x0 + j + d * direction */
                int16_t *cv = cur + d * TILE;
#pragma omp simd
                for (int j = 0; j < TILE; ++j) { /* h_step16's form; rows -1 and D of the state are the sentinel */
                    int16_t best = (int16_t)(low[j] + pen_of(pen->p2, c1[j], g[j]));
                    best = pv[j] < best ? pv[j] : best;
                    int16_t lo = (int16_t)(pv[j - TILE] + pen_of(k_lo, c1[j], g[j]));
                    int16_t hi = (int16_t)(pv[j + TILE] + pen_of(k_hi, c1[j], g[j]));
                    best = lo < best ? lo : best;
                    best = hi < best ? hi : best;
                    cv[j] = (int16_t)(s[j] + best - low[j]);
                }
                size_t at = base + d * plane + (size_t)y * width + x0;
                if (v->g.is_half) {
                    uint16_t *o = out + at;
#pragma omp simd
                    for (int j = 0; j < nx; ++j) o[j] = (uint16_t)(pass == 0 ? cv[j] : o[j] + cv[j]);
                } else {
                    for (int j = 0; j < nx; ++j) {
                        uint16_t *o = out + 2 * (at + j);
                        *o = (uint16_t)(pass == 0 ? cv[j] : *o + cv[j]);
                    }
                }
            }
            int16_t *t = prev; prev = cur; cur = t;
        }
    }
}

/* --------------------------------------------------------------------------------------- horizontal paths */
/* One horizontal step over D contiguous disparities (h_one of sgm_common.h on int16); acc (int32) gets cur.
 * min(a[d], a[d-1] + P1, a[d+1] + P1, P2) with a = prev - low is computed as min(prev[d], prev[d-1] + P1,
 * prev[d+1] + P1, low + P2) - low (the same integers); prev[-1] and prev[D] hold the sentinel (penalties16). */
static inline __attribute__((always_inline)) void h_step16(int16_t *restrict cur, const int16_t *restrict prev,
                                                           const int16_t *restrict cost, int32_t *restrict acc,
                                                           const int16_t *g, int direction,
                                                           const penalties16 *pen, int16_t c1, int n_disp,
                                                           int first) {
    int16_t low = INT16_MAX;
#pragma omp simd reduction(min : low)
    for (int d = 0; d < n_disp; ++d) low = prev[d] < low ? prev[d] : low;
    const int16_t p2b = pen_of(pen->p2, c1, 0), p2o = pen_of(pen->p2, c1, 1), p2a = pen_of(pen->p2, c1, 2);
    const int16_t p1b = pen_of(pen->p1h, c1, 0), p1o = pen_of(pen->p1h, c1, 1), p1a = pen_of(pen->p1h, c1, 2);
#pragma omp simd
    for (int d = 0; d < n_disp; ++d) {
        int16_t c2 = g[d * direction];
        int16_t p = c2 == 0 ? p2b : (c2 == 2 ? p2a : p2o);
        int16_t k = c2 == 0 ? p1b : (c2 == 2 ? p1a : p1o);
        int16_t best = (int16_t)(low + p);
        best = prev[d] < best ? prev[d] : best;
        int16_t lo = (int16_t)(prev[d - 1] + k), hi = (int16_t)(prev[d + 1] + k);
        best = lo < best ? lo : best;
        best = hi < best ? hi : best;
        int16_t val = (int16_t)(cost[d] + best - low);
        cur[d] = val;
        acc[d] = first ? val : acc[d] + val;
    }
}

static void horizontal_row16(const view16 *v, size_t base, int y, const float *ref, const float *other,
                             const penalties16 *pen, int write_back, float *disp_row, void *work) {
    const int n_disp = v->g.n_disp, width = v->g.width, direction = v->g.direction;
    const size_t plane = (size_t)v->g.height * width;
    /* work: acc (W*D int32) | row floats (W) | costs (W*D int16) | prev, cur (D + 32 each) | classes (W + 2D) */
    int32_t *acc = work;
    float *row = (float *)(acc + (size_t)width * n_disp);
    int16_t *c = (int16_t *)(row + width);
    int16_t *prev = c + (size_t)width * n_disp + 16, *cur = prev + n_disp + 32; /* a sentinel on each side */
    int16_t *gcls = cur + n_disp + 32 + n_disp; /* gcls[m] for m in [-D, W + D) */
    int16_t *qrow = gcls + width + n_disp;
    /* (D, W) -> (W, D) in chunks of XCHUNK columns, so that the chunk's (XCHUNK, D) block stays in L1 */
    for (int x0 = 0; x0 < width; x0 += XCHUNK) {
        const int nx = width - x0 < XCHUNK ? width - x0 : XCHUNK;
        for (int d = 0; d < n_disp; ++d) {
            load_view_row16(qrow, row, v, base, d, y, x0, nx);
            for (int j = 0; j < nx; ++j) c[(size_t)(x0 + j) * n_disp + d] = qrow[j];
        }
    }
    for (int m = -n_disp; m < width + n_disp; ++m)
        gcls[m] = grad_class((m >= 1 && m < width) ? fabsf(other[m] - other[m - 1]) : OUT_OF_BOUNDS_GRADIENT,
                             pen->tau);
    prev[-1] = prev[n_disp] = cur[-1] = cur[n_disp] = pen->sentinel;
    /* left -> right */
    memcpy(prev, c, sizeof(int16_t) * n_disp);
    for (int d = 0; d < n_disp; ++d) acc[d] = prev[d];
    for (int x = 1; x < width; ++x) {
        int16_t c1 = grad_class(fabsf(ref[x] - ref[x - 1]), pen->tau);
        if (direction > 0)
            h_step16(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, gcls + x, 1, pen, c1, n_disp, 1);
        else
            h_step16(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, gcls + x, -1, pen, c1, n_disp, 1);
        int16_t *t = prev; prev = cur; cur = t;
    }
    /* right -> left */
    memcpy(prev, c + (size_t)(width - 1) * n_disp, sizeof(int16_t) * n_disp);
    for (int d = 0; d < n_disp; ++d) acc[(size_t)(width - 1) * n_disp + d] += prev[d];
    for (int x = width - 2; x >= 0; --x) {
        int16_t c1 = grad_class(fabsf(ref[x + 1] - ref[x]), pen->tau);
        if (direction > 0)
            h_step16(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, gcls + x + 1, 1, pen, c1, n_disp,
                     0);
        else
            h_step16(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, gcls + x + 1, -1, pen, c1,
                     n_disp, 0);
        int16_t *t = prev; prev = cur; cur = t;
    }
    /* add the vertical paths (the uint16 sums of the work volume), then the winner-takes-all: the first minimum
     * is the minimum of the keys (sum << shift) | d; then the write-back. In chunks of XCHUNK columns. */
    const uint16_t *vert = acc16(v);
    const float unit = 0.25f / v->scale;
    int shift = 0;
    while ((1 << shift) < n_disp) ++shift;
    for (int x0 = 0; x0 < width; x0 += XCHUNK) {
        const int nx = width - x0 < XCHUNK ? width - x0 : XCHUNK;
        for (int d = 0; d < n_disp; ++d) {
            size_t at = base + d * plane + (size_t)y * width + x0;
            int32_t *a = acc + (size_t)x0 * n_disp + d;
            if (v->g.is_half) {
                const uint16_t *s = vert + at;
                for (int j = 0; j < nx; ++j) a[(size_t)j * n_disp] += s[j];
            } else {
                const uint16_t *s = vert + 2 * at;
                for (int j = 0; j < nx; ++j) a[(size_t)j * n_disp] += s[2 * j];
            }
        }
        for (int j = 0; j < nx; ++j) {
            const int32_t *a = acc + (size_t)(x0 + j) * n_disp;
            int32_t key = INT32_MAX;
#pragma omp simd reduction(min : key)
            for (int d = 0; d < n_disp; ++d) {
                int32_t k = (a[d] << shift) | d;
                key = k < key ? k : key;
            }
            disp_row[x0 + j] = (float)(key & ((1 << shift) - 1));
            row[j] = (float)(key >> shift);
        }
        if (!write_back) continue;
        for (int d = 0; d < n_disp; ++d) {
            size_t at = base + d * plane + (size_t)y * width + x0;
            const int32_t *a = acc + (size_t)x0 * n_disp + d;
            if (v->g.is_half) {
                half *o = (half *)v->g.acc + at;
                for (int j = 0; j < nx; ++j) o[j] = (half)(((float)a[(size_t)j * n_disp] - row[j]) * unit);
            } else {
                float *o = (float *)v->g.acc + at;
                for (int j = 0; j < nx; ++j) o[j] = ((float)a[(size_t)j * n_disp] - row[j]) * unit;
            }
        }
    }
}

/* Returns 0 on success, 1 when a work buffer could not be allocated. disp is (B, H, W) float32; p2q, p1hq, p1vq
 * are the quantised penalties of the three gradient cases (below, otherwise, above). */
int sl_sgm4_int16(const void *cost, void *acc, float *disp, const float *ref, const float *other, int is_half,
                  int batch, int n_disp, int height, int width, int direction, int border, float invalid,
                  float offset, float scale, int qmax, const int16_t *p2q, const int16_t *p1hq,
                  const int16_t *p1vq, float tau, int write_back, int threads) {
    penalties16 pen;
    pen.tau = tau;
    int16_t p1max = 0;
    for (int i = 0; i < 3; ++i) {
        pen.p2[i] = p2q[i];
        pen.p1h[i] = p1hq[i];
        pen.p1v[i] = p1vq[i];
        p1max = p1hq[i] > p1max ? p1hq[i] : p1max;
        p1max = p1vq[i] > p1max ? p1vq[i] : p1max;
    }
    pen.sentinel = (int16_t)(INT16_MAX - p1max);
    view16 view = {{cost, acc, is_half, n_disp, height, width, direction, border, invalid}, offset, scale, qmax};
    const size_t plane = (size_t)height * width, volume = (size_t)n_disp * plane;
    int failed = 0;
    const size_t hbuf = sizeof(int32_t) * (size_t)width * n_disp + sizeof(float) * (size_t)width +
                        sizeof(int16_t) * ((size_t)width * n_disp + 4 * (size_t)n_disp + 2 * (size_t)width + 160);
    const size_t vbuf = sizeof(int16_t) * (3 * (size_t)n_disp * TILE + 7 * TILE + 2 * (size_t)n_disp + 64) +
                        sizeof(float) * TILE;
    const int tiles = (width + TILE - 1) / TILE;
#pragma omp parallel num_threads(threads)
    {
        void *buf = malloc(hbuf > vbuf ? hbuf : vbuf);
        if (buf != NULL) memset(buf, 0, hbuf > vbuf ? hbuf : vbuf); /* the lanes past a narrow tile's columns */
        if (team_allocated(buf != NULL, &failed)) {
#pragma omp for schedule(dynamic, 1)
            for (long t = 0; t < (long)batch * tiles; ++t) {
                long b = t / tiles;
                int x0 = (int)(t % tiles) * TILE;
                int nx = width - x0 < TILE ? width - x0 : TILE;
                vertical_tile16(&view, b * volume, ref + b * plane, other + b * plane, &pen, x0, nx, buf);
            }
            /* implicit barrier: the rows add the vertical paths */
#pragma omp for schedule(dynamic, 4)
            for (long t = 0; t < (long)batch * height; ++t) {
                long b = t / height, y = t % height;
                horizontal_row16(&view, b * volume, (int)y, ref + b * plane + y * width,
                                 other + b * plane + y * width, &pen, write_back, disp + b * plane + y * width, buf);
            }
        }
        free(buf);
    }
    return failed;
}
