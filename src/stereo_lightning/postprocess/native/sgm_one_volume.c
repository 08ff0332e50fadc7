/*
 * Four-path semi-global matching of either view from the one left-reference volume, fused with the
 * winner-takes-all selection: the native kernel of stereo_lightning.postprocess.one_volume. Same recursion and
 * penalties as sgm.c (the rules are in the docstring of stereo_lightning.postprocess.sgm).
 *
 * Input: cost, the raw left-reference volume (B, D, H, W) in float32 or float16 storage, with the entries
 * without a partner pixel already set but *without* the border fix. Both views are read through an index map
 * that applies the border fix of n = border columns on the fly (MC-CNN fixBorder):
 *   left view  (direction -1): C_L(d, y, x) = cost(d, y, min(x, W - n - 1))
 *   right view (direction +1): C_R(d, y, x) = cost(d, y, max(x, n) + d)   (invalid where max(x, n) + d >= W)
 * since the two views hold the same pair scores (C_R(d, y, x) = C_L(d, y, x + d)).
 *
 * Passes: the vertical paths run first, one tile of TILE columns per task, and store 0.25 (L_tb + L_bt) in
 * acc (same storage type as cost); then one task per image row runs the horizontal paths, adds the row of acc
 * and writes the arg-min (first minimum) to disp; with write_back it also stores the aggregated row into acc,
 * which then holds the post-SGM volume of the view. Everything is computed in float32; with normalize each
 * path (and the stored result) is shifted by its per-pixel minimum over d first, which changes neither the
 * arg-min nor the parabola of the sub-pixel step but keeps the values near the winner small, where float16
 * is most precise.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "one_volume_view.h"
#include "sgm_common.h"
#include "team.h"

/* ----------------------------------------------------------------------------------------- vertical paths */
/* Add 0.25 * (path - shift) of one row (D x TILE state) into acc (first pass: assign). */
static void v_store(const volume_view *v, size_t base, int y, int x0, int nx, const float *state, const float *low,
                    int normalize, int first, float *tmp) {
    const size_t plane = (size_t)v->height * v->width;
    for (int d = 0; d < v->n_disp; ++d) {
        const float *s = state + d * TILE;
        size_t at = base + d * plane + (size_t)y * v->width + x0;
        if (!first) load_run(tmp, v->acc, v->is_half, at, nx);
#pragma omp simd
        for (int j = 0; j < nx; ++j) {
            float val = 0.25f * (normalize ? s[j] - low[j] : s[j]);
            tmp[j] = first ? val : tmp[j] + val;
        }
        store_run(v->acc, v->is_half, at, tmp, nx);
    }
}

static void vertical_tile(const volume_view *v, size_t base, const float *ref, const float *other,
                          const penalties *pen, float ratio, float alpha1, int normalize, int x0, int nx, float *buf) {
    const int n_disp = v->n_disp, height = v->height, width = v->width, direction = v->direction;
    /* buf: prev, cur, src (D*TILE each) | low, d1, tmp (TILE each) | padded gradient row (TILE + 2D) */
    float *prev = buf, *cur = buf + n_disp * TILE, *src = cur + n_disp * TILE;
    float *low = src + n_disp * TILE, *d1 = low + TILE, *tmp = d1 + TILE, *grow = tmp + TILE;
    const int lo_m = x0 - n_disp;
    const int n_m = nx + 2 * n_disp;
    for (int pass = 0; pass < 2; ++pass) {
        float k_lo = pass == 0 ? ratio / alpha1 : ratio, k_hi = pass == 0 ? ratio : ratio / alpha1;
        int start = pass == 0 ? 0 : height - 1, step = pass == 0 ? 1 : -1;
        for (int d = 0; d < n_disp; ++d) load_view_row(prev + d * TILE, v, base, d, start, x0, nx);
        for (int j = 0; j < nx; ++j) low[j] = INFINITY;
        for (int d = 0; d < n_disp; ++d)
            for (int j = 0; j < nx; ++j) low[j] = prev[d * TILE + j] < low[j] ? prev[d * TILE + j] : low[j];
        v_store(v, base, start, x0, nx, prev, low, normalize, pass == 0, tmp);
        for (int i = 1; i < height; ++i) {
            int y = start + i * step;
            int e = pass == 0 ? y : y + 1;
            const float *r1 = ref + (size_t)e * width + x0, *r0 = ref + (size_t)(e - 1) * width + x0;
            const float *o1 = other + (size_t)e * width, *o0 = other + (size_t)(e - 1) * width;
            for (int j = 0; j < nx; ++j) d1[j] = fabsf(r1[j] - r0[j]);
            for (int k = 0; k < n_m; ++k) {
                int m = lo_m + k;
                grow[k] = (m >= 0 && m < width) ? fabsf(o1[m] - o0[m]) : OUT_OF_BOUNDS_GRADIENT;
            }
            for (int d = 0; d < n_disp; ++d) load_view_row(src + d * TILE, v, base, d, y, x0, nx);
            /* low holds min_d of prev */
            for (int d = 0; d < n_disp; ++d) {
                const float *pv = prev + d * TILE;
                const float *g = grow + n_disp + d * direction;
                float *cv = cur + d * TILE;
                const float *s = src + d * TILE;
                if (n_disp == 1)
                    v_row(cv, pv, s, low, d1, g, pen, k_lo, k_hi, nx, 0, 0);
                else if (d == 0)
                    v_row(cv, pv, s, low, d1, g, pen, k_lo, k_hi, nx, 0, 1);
                else if (d == n_disp - 1)
                    v_row(cv, pv, s, low, d1, g, pen, k_lo, k_hi, nx, 1, 0);
                else
                    v_row(cv, pv, s, low, d1, g, pen, k_lo, k_hi, nx, 1, 1);
            }
            for (int j = 0; j < nx; ++j) low[j] = INFINITY;
            for (int d = 0; d < n_disp; ++d) {
                const float *cv = cur + d * TILE;
#pragma omp simd
                for (int j = 0; j < nx; ++j) low[j] = cv[j] < low[j] ? cv[j] : low[j];
            }
            v_store(v, base, y, x0, nx, cur, low, normalize, pass == 0, tmp);
            float *t = prev; prev = cur; cur = t;
        }
    }
}

/* --------------------------------------------------------------------------------------- horizontal paths */
static inline __attribute__((always_inline)) float min_of(const float *x, int n) {
    float low = INFINITY;
#pragma omp simd reduction(min : low)
    for (int d = 0; d < n; ++d) low = x[d] < low ? x[d] : low;
    return low;
}

/* The index of the first minimum of x[0 .. n - 1] and the minimum, as the scalar scan `if (x[d] < low)` from
 * low = x[0] gives them (NaNs are never taken; a NaN at 0 is): a vector minimum, then a search for its first
 * occurrence 16 at a time, with no loop-carried compare-and-move chain (4-5 cycles per disparity). */
static inline int first_argmin(const float *x, int n, float *low_out) {
    float low = x[0];
    if (low == low) {
        float rest = min_of(x, n);
        low = rest < low ? rest : low;
    }
    int d = 0;
    if (low == low) {
        for (; d + 16 <= n; d += 16) {
            int hit = 0;
#pragma omp simd reduction(| : hit)
            for (int k = 0; k < 16; ++k) hit |= x[d + k] == low;
            if (hit) break;
        }
        while (d < n && x[d] != low) ++d;
        if (d == n) d = 0;
    }
    *low_out = low;
    return d;
}

/* One step; acc receives 0.25 * (cur - shift) where shift is min(cur) (normalize) or 0. */
static inline __attribute__((always_inline)) void h_step(float *restrict cur, const float *restrict prev,
                                                         const float *restrict cost, float *restrict acc,
                                                         const float *g, int direction, const penalties *pen,
                                                         float d1, float k, int n_disp, int first, int normalize) {
    float low = min_of(prev, n_disp);
    if (n_disp == 1) {
        h_one(cur, prev, cost, acc, g, direction, pen, d1, low, k, 0, 0, 0, first);
    } else {
        h_one(cur, prev, cost, acc, g, direction, pen, d1, low, k, 0, 0, 1, first);
#pragma omp simd
        for (int d = 1; d < n_disp - 1; ++d)
            h_one(cur, prev, cost, acc, g, direction, pen, d1, low, k, d, 1, 1, first);
        h_one(cur, prev, cost, acc, g, direction, pen, d1, low, k, n_disp - 1, 1, 0, first);
    }
    if (normalize) {
        float shift = 0.25f * min_of(cur, n_disp);
#pragma omp simd
        for (int d = 0; d < n_disp; ++d) acc[d] -= shift;
    }
}

/* The first path value of a row end: acc = 0.25 * (c - shift) (assign) or acc += that. */
static void h_first(float *restrict acc, const float *restrict c, int n_disp, int first, int normalize) {
    float shift = normalize ? min_of(c, n_disp) : 0.0f;
    for (int d = 0; d < n_disp; ++d) {
        float val = 0.25f * (c[d] - shift);
        acc[d] = first ? val : acc[d] + val;
    }
}

/* The (D, W) <-> (W, D) transpositions of a row go through TB plane rows at a time (a TB x W block, in L1 / L2), so
 * each column's TB disparities are written or read as one contiguous run instead of TB strided elements. */
#define TB 16

static void horizontal_row(const volume_view *v, size_t base, int y, const float *ref, const float *other,
                           const penalties *pen, float ratio, int normalize, int write_back, float *disp_row,
                           float *buf) {
    const int n_disp = v->n_disp, width = v->width, direction = v->direction;
    const size_t plane = (size_t)v->height * width;
    /* buf: costs (W*D) | acc (W*D) | prev, cur (D each) | padded gradient (W + 2D) | rows (TB*W) */
    float *c = buf, *acc = buf + (size_t)width * n_disp;
    float *prev = acc + (size_t)width * n_disp, *cur = prev + n_disp;
    float *grad = cur + 2 * n_disp;
    float *rows = grad + width + n_disp;
    /* (D, W) -> (W, D) */
    for (int d0 = 0; d0 < n_disp; d0 += TB) {
        const int nb = n_disp - d0 < TB ? n_disp - d0 : TB;
        for (int k = 0; k < nb; ++k) load_view_row(rows + (size_t)k * width, v, base, d0 + k, y, 0, width);
        for (int x = 0; x < width; ++x) {
            float *dst = c + (size_t)x * n_disp + d0;
            for (int k = 0; k < nb; ++k) dst[k] = rows[(size_t)k * width + x];
        }
    }
    for (int m = -n_disp; m < width + n_disp; ++m)
        grad[m] = (m >= 1 && m < width) ? fabsf(other[m] - other[m - 1]) : OUT_OF_BOUNDS_GRADIENT;
    /* left -> right */
    memcpy(prev, c, sizeof(float) * n_disp);
    h_first(acc, prev, n_disp, 1, normalize);
    for (int x = 1; x < width; ++x) {
        float d1 = fabsf(ref[x] - ref[x - 1]);
        if (direction > 0)
            h_step(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, grad + x, 1, pen, d1, ratio, n_disp,
                   1, normalize);
        else
            h_step(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, grad + x, -1, pen, d1, ratio, n_disp,
                   1, normalize);
        float *t = prev; prev = cur; cur = t;
    }
    /* right -> left */
    const float *last = c + (size_t)(width - 1) * n_disp;
    memcpy(prev, last, sizeof(float) * n_disp);
    h_first(acc + (size_t)(width - 1) * n_disp, prev, n_disp, 0, normalize);
    for (int x = width - 2; x >= 0; --x) {
        float d1 = fabsf(ref[x + 1] - ref[x]);
        if (direction > 0)
            h_step(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, grad + x + 1, 1, pen, d1, ratio,
                   n_disp, 0, normalize);
        else
            h_step(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, grad + x + 1, -1, pen, d1, ratio,
                   n_disp, 0, normalize);
        float *t = prev; prev = cur; cur = t;
    }
    /* add the vertical paths: acc (W, D) += vertical (D, W); c is free now */
    for (int d0 = 0; d0 < n_disp; d0 += TB) {
        const int nb = n_disp - d0 < TB ? n_disp - d0 : TB;
        for (int k = 0; k < nb; ++k)
            load_run(rows + (size_t)k * width, v->acc, v->is_half, base + (d0 + k) * plane + (size_t)y * width, width);
        for (int x = 0; x < width; ++x) {
            float *dst = acc + (size_t)x * n_disp + d0;
            for (int k = 0; k < nb; ++k) dst[k] += rows[(size_t)k * width + x];
        }
    }
    /* winner-takes-all (first minimum), and the shift of the stored row */
    for (int x = 0; x < width; ++x) {
        float low;
        int arg = first_argmin(acc + (size_t)x * n_disp, n_disp, &low);
        disp_row[x] = (float)arg;
        c[x] = normalize ? low : 0.0f;
    }
    if (!write_back) return;
    for (int d0 = 0; d0 < n_disp; d0 += TB) {
        const int nb = n_disp - d0 < TB ? n_disp - d0 : TB;
        for (int x = 0; x < width; ++x) {
            const float *src = acc + (size_t)x * n_disp + d0;
            for (int k = 0; k < nb; ++k) rows[(size_t)k * width + x] = src[k] - c[x];
        }
        for (int k = 0; k < nb; ++k)
            store_run(v->acc, v->is_half, base + (d0 + k) * plane + (size_t)y * width, rows + (size_t)k * width, width);
    }
}

/* Returns 0 on success, 1 when a work buffer could not be allocated. disp is (B, H, W) float32. */
int sl_sgm4_one_volume(const void *cost, void *acc, float *disp, const float *ref, const float *other, int is_half,
                 int batch, int n_disp, int height, int width, int direction, int border, float invalid, float p2,
                 float ratio, float q1, float q2, float alpha1, float tau, int normalize, int write_back,
                 int threads) {
    penalties pen = {tau, p2, p2 / q1, p2 / (q1 * q2)};
    volume_view view = {cost, acc, is_half, n_disp, height, width, direction, border, invalid};
    const size_t plane = (size_t)height * width, volume = (size_t)n_disp * plane;
    int failed = 0;
    const size_t hbuf = 2 * (size_t)width * n_disp + 4 * (size_t)n_disp + (1 + TB) * (size_t)width;
    const size_t vbuf = 3 * (size_t)n_disp * TILE + 4 * TILE + 2 * (size_t)n_disp;
    const int span = tile_span(width, threads), tiles = (width + span - 1) / span;
#pragma omp parallel num_threads(threads)
    {
        float *buf = malloc(sizeof(float) * (hbuf > vbuf ? hbuf : vbuf));
        if (team_allocated(buf != NULL, &failed)) {
#pragma omp for schedule(dynamic, 1)
            for (long t = 0; t < (long)batch * tiles; ++t) {
                long b = t / tiles;
                int x0 = (int)(t % tiles) * span;
                int nx = width - x0 < span ? width - x0 : span;
                vertical_tile(&view, b * volume, ref + b * plane, other + b * plane, &pen, ratio, alpha1, normalize,
                              x0, nx, buf);
            }
            /* implicit barrier: the rows add the vertical paths */
#pragma omp for schedule(dynamic, 4)
            for (long t = 0; t < (long)batch * height; ++t) {
                long b = t / height, y = t % height;
                horizontal_row(&view, b * volume, (int)y, ref + b * plane + y * width, other + b * plane + y * width,
                               &pen, ratio, normalize, write_back, disp + b * plane + y * width, buf);
            }
        }
        free(buf);
    }
    return failed;
}
