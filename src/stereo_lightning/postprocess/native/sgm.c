/*
 * Four-path semi-global matching on the CPU (float32), the native backend of
 * stereo_lightning.postprocess.sgm.semi_global_matching. Same rules as the tensor implementation (see its
 * module docstring); the tests compare the two on random volumes.
 *
 * Layout: cost and out are contiguous (B, D, H, W); ref and other are contiguous (B, H, W) (channel 0 of the
 * normalised images, already in the roles chosen by the caller). out = mean of the four path costs.
 *
 * Horizontal paths: one image row per task. The row's (D, W) slab is transposed into a (W, D) buffer, so each
 * step reads one contiguous vector of D costs; both paths accumulate into a (W, D) buffer that is written back
 * (assigned: the horizontal pass runs first). Vertical paths: one tile of TILE columns per task, state
 * (D, TILE), vectorised across the columns; they add into out.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "sgm_common.h"
#include "team.h"

static inline __attribute__((always_inline)) void h_step(float *restrict cur, const float *restrict prev,
                                                         const float *restrict cost, float *restrict acc,
                                                         const float *g, int direction, const penalties *pen,
                                                         float d1, float k, int n_disp, int first) {
    float low = INFINITY;
#pragma omp simd reduction(min : low)
    for (int d = 0; d < n_disp; ++d) low = prev[d] < low ? prev[d] : low;
    if (n_disp == 1) {
        h_one(cur, prev, cost, acc, g, direction, pen, d1, low, k, 0, 0, 0, first);
        return;
    }
    h_one(cur, prev, cost, acc, g, direction, pen, d1, low, k, 0, 0, 1, first);
#pragma omp simd
    for (int d = 1; d < n_disp - 1; ++d) h_one(cur, prev, cost, acc, g, direction, pen, d1, low, k, d, 1, 1, first);
    h_one(cur, prev, cost, acc, g, direction, pen, d1, low, k, n_disp - 1, 1, 0, first);
}

static void horizontal_row(const float *cost, float *out, const float *ref, const float *other, int n_disp,
                           int height, int width, int direction, const penalties *pen, float ratio,
                           float *buf) {
    /* buf: costs (W*D) | acc (W*D) | prev, cur (D each) | padded gradient (W + 2D) */
    float *c = buf, *acc = buf + (size_t)width * n_disp;
    float *prev = acc + (size_t)width * n_disp, *cur = prev + n_disp;
    float *grad = cur + 2 * n_disp; /* grad[m] valid for m in [-D, W + D) */
    const size_t plane = (size_t)height * width;
    /* (D, W) -> (W, D) in blocks of 16 x 16, so reads and writes both stay within a few cache lines. */
    for (int d0 = 0; d0 < n_disp; d0 += 16)
        for (int x0 = 0; x0 < width; x0 += 16) {
            int d1 = d0 + 16 < n_disp ? d0 + 16 : n_disp, x1 = x0 + 16 < width ? x0 + 16 : width;
            for (int d = d0; d < d1; ++d) {
                const float *row = cost + d * plane;
                for (int x = x0; x < x1; ++x) c[(size_t)x * n_disp + d] = row[x];
            }
        }
    /* grad[m] = |other(m) - other(m - 1)| for m = 1..W-1; out-of-image matches get OUT_OF_BOUNDS_GRADIENT. */
    for (int m = -n_disp; m < width + n_disp; ++m)
        grad[m] = (m >= 1 && m < width) ? fabsf(other[m] - other[m - 1]) : OUT_OF_BOUNDS_GRADIENT;
    /* left -> right */
    memcpy(prev, c, sizeof(float) * n_disp);
    for (int d = 0; d < n_disp; ++d) acc[d] = 0.25f * prev[d];
    for (int x = 1; x < width; ++x) {
        float d1 = fabsf(ref[x] - ref[x - 1]); /* edge joining columns x - 1 and x */
        if (direction > 0) /* a literal direction lets the compiler vectorise the gradient reads */
            h_step(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, grad + x, 1, pen, d1, ratio, n_disp, 1);
        else
            h_step(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, grad + x, -1, pen, d1, ratio, n_disp,
                   1);
        float *t = prev; prev = cur; cur = t;
    }
    /* right -> left */
    const float *last = c + (size_t)(width - 1) * n_disp;
    memcpy(prev, last, sizeof(float) * n_disp);
    for (int d = 0; d < n_disp; ++d) acc[(size_t)(width - 1) * n_disp + d] += 0.25f * prev[d];
    for (int x = width - 2; x >= 0; --x) {
        float d1 = fabsf(ref[x + 1] - ref[x]); /* edge joining columns x and x + 1 */
        if (direction > 0)
            h_step(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, grad + x + 1, 1, pen, d1, ratio,
                   n_disp, 0);
        else
            h_step(cur, prev, c + (size_t)x * n_disp, acc + (size_t)x * n_disp, grad + x + 1, -1, pen, d1, ratio,
                   n_disp, 0);
        float *t = prev; prev = cur; cur = t;
    }
    for (int d0 = 0; d0 < n_disp; d0 += 16)
        for (int x0 = 0; x0 < width; x0 += 16) {
            int d1 = d0 + 16 < n_disp ? d0 + 16 : n_disp, x1 = x0 + 16 < width ? x0 + 16 : width;
            for (int d = d0; d < d1; ++d) {
                float *row = out + d * plane;
                for (int x = x0; x < x1; ++x) row[x] = acc[(size_t)x * n_disp + d];
            }
        }
}

/* v_row (sgm_common.h), then the row's share of the mean of the four paths added into the output row o. */
static inline __attribute__((always_inline)) void v_row_acc(float *restrict cv, const float *restrict pv,
                                                            const float *restrict src, float *restrict o,
                                                            const float *restrict low, const float *restrict d1,
                                                            const float *g, const penalties *pen, float k_lo,
                                                            float k_hi, int nx, int lo, int hi) {
    v_row(cv, pv, src, low, d1, g, pen, k_lo, k_hi, nx, lo, hi);
#pragma omp simd
    for (int j = 0; j < nx; ++j) o[j] += 0.25f * cv[j];
}

static void vertical_tile(const float *cost, float *out, const float *ref, const float *other, int n_disp,
                          int height, int width, int direction, const penalties *pen, float ratio, float alpha1,
                          int x0, int nx, float *buf) {
    /* buf: prev, cur (D*TILE each) | low, d1 (TILE each) | padded gradient row (TILE + 2D) */
    float *prev = buf, *cur = buf + n_disp * TILE;
    float *low = cur + n_disp * TILE, *d1 = low + TILE, *grow = d1 + TILE;
    const size_t plane = (size_t)height * width;
    const int lo_m = x0 - n_disp; /* grow[k] is the gradient at column lo_m + k */
    const int n_m = nx + 2 * n_disp;
    for (int pass = 0; pass < 2; ++pass) {
        /* top->bottom: d-1 -> d uses P1 / alpha1; bottom->top: d+1 -> d does. */
        float k_lo = pass == 0 ? ratio / alpha1 : ratio, k_hi = pass == 0 ? ratio : ratio / alpha1;
        int start = pass == 0 ? 0 : height - 1, step = pass == 0 ? 1 : -1;
        for (int d = 0; d < n_disp; ++d) {
            const float *src = cost + d * plane + (size_t)start * width + x0;
            float *o = out + d * plane + (size_t)start * width + x0;
            for (int j = 0; j < nx; ++j) {
                prev[d * TILE + j] = src[j];
                o[j] += 0.25f * src[j];
            }
        }
        for (int i = 1; i < height; ++i) {
            int y = start + i * step;
            int e = pass == 0 ? y : y + 1; /* edge joining rows e - 1 and e */
            const float *r1 = ref + (size_t)e * width + x0, *r0 = ref + (size_t)(e - 1) * width + x0;
            const float *o1 = other + (size_t)e * width, *o0 = other + (size_t)(e - 1) * width;
            for (int j = 0; j < nx; ++j) d1[j] = fabsf(r1[j] - r0[j]);
            for (int k = 0; k < n_m; ++k) {
                int m = lo_m + k;
                grow[k] = (m >= 0 && m < width) ? fabsf(o1[m] - o0[m]) : OUT_OF_BOUNDS_GRADIENT;
            }
            for (int j = 0; j < nx; ++j) low[j] = INFINITY;
            for (int d = 0; d < n_disp; ++d) {
                const float *pv = prev + d * TILE;
#pragma omp simd
                for (int j = 0; j < nx; ++j) low[j] = pv[j] < low[j] ? pv[j] : low[j];
            }
            for (int d = 0; d < n_disp; ++d) {
                const float *pv = prev + d * TILE;
                const float *g = grow + n_disp + d * direction; /* column x0 + j + d * direction */
                const float *src = cost + d * plane + (size_t)y * width + x0;
                float *o = out + d * plane + (size_t)y * width + x0;
                float *cv = cur + d * TILE;
                if (n_disp == 1)
                    v_row_acc(cv, pv, src, o, low, d1, g, pen, k_lo, k_hi, nx, 0, 0);
                else if (d == 0)
                    v_row_acc(cv, pv, src, o, low, d1, g, pen, k_lo, k_hi, nx, 0, 1);
                else if (d == n_disp - 1)
                    v_row_acc(cv, pv, src, o, low, d1, g, pen, k_lo, k_hi, nx, 1, 0);
                else
                    v_row_acc(cv, pv, src, o, low, d1, g, pen, k_lo, k_hi, nx, 1, 1);
            }
            float *t = prev; prev = cur; cur = t;
        }
    }
}

/* Returns 0 on success, 1 when a work buffer could not be allocated. */
int sl_sgm4(const float *cost, float *out, const float *ref, const float *other, int batch, int n_disp,
            int height, int width, int direction, float p2, float ratio, float q1, float q2, float alpha1,
            float tau, int threads) {
    penalties pen = {tau, p2, p2 / q1, p2 / (q1 * q2)};
    const size_t plane = (size_t)height * width, volume = (size_t)n_disp * plane;
    int failed = 0;
    const size_t hbuf = 2 * (size_t)width * n_disp + 4 * (size_t)n_disp + width;
    const size_t vbuf = 2 * (size_t)n_disp * TILE + 3 * TILE + 2 * (size_t)n_disp;
    const int span = tile_span(width, threads), tiles = (width + span - 1) / span;
#pragma omp parallel num_threads(threads)
    {
        float *buf = malloc(sizeof(float) * (hbuf > vbuf ? hbuf : vbuf));
        if (team_allocated(buf != NULL, &failed)) {
#pragma omp for schedule(dynamic, 4)
            for (long t = 0; t < (long)batch * height; ++t) {
                long b = t / height, y = t % height;
                horizontal_row(cost + b * volume + y * width, out + b * volume + y * width,
                               ref + b * plane + y * width, other + b * plane + y * width, n_disp, height, width,
                               direction, &pen, ratio, buf);
            }
            /* implicit barrier: the vertical paths add into the horizontal result */
#pragma omp for schedule(dynamic, 1)
            for (long t = 0; t < (long)batch * tiles; ++t) {
                long b = t / tiles;
                int x0 = (int)(t % tiles) * span;
                int nx = width - x0 < span ? width - x0 : span;
                vertical_tile(cost + b * volume, out + b * volume, ref + b * plane, other + b * plane, n_disp,
                              height, width, direction, &pen, ratio, alpha1, x0, nx, buf);
            }
        }
        free(buf);
    }
    return failed;
}
