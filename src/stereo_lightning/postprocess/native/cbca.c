/*
 * One cross-based cost aggregation pass on the CPU (float32 costs, float64 sums), the native backend of
 * stereo_lightning.postprocess.cbca.cross_based_aggregation. Same region and the same two prefix sums as the
 * tensor implementation (see its module docstring); the tests compare the two on random volumes.
 *
 * cost / out: contiguous (B, D, H, W). Arms: contiguous int32 (B, H, W) planes of the first and the exclusive
 * last column (lo_h, hi_h) and row (lo_v, hi_v) of each pixel's arms, for the reference image (at p) and the
 * other image (at q = p + d * direction). One task per (b, d) plane.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "team.h"

static void aggregate_plane(const float *cost, float *out, const int32_t *r_lo_h, const int32_t *r_hi_h,
                            const int32_t *r_lo_v, const int32_t *r_hi_v, const int32_t *o_lo_h,
                            const int32_t *o_hi_h, const int32_t *o_lo_v, const int32_t *o_hi_v, int height,
                            int width, int shift, double *prefix, int32_t *counts, double *row) {
    const int x0 = shift < 0 ? -shift : 0, x1 = shift > 0 ? width - shift : width;
    if (x1 <= x0) {
        memcpy(out, cost, sizeof(float) * (size_t)height * width);
        return;
    }
    /* prefix / counts: (H + 1) x W column prefix sums of the horizontal span sums / pixel counts. */
    memset(prefix, 0, sizeof(double) * width);
    memset(counts, 0, sizeof(int32_t) * width);
    for (int y = 0; y < height; ++y) {
        const float *c = cost + (size_t)y * width;
        row[0] = 0.0;
        for (int x = 0; x < width; ++x) row[x + 1] = row[x] + (double)c[x];
        const size_t base = (size_t)y * width;
        double *p_prev = prefix + base, *p_next = prefix + base + width;
        int32_t *c_prev = counts + base, *c_next = counts + base + width;
        for (int x = 0; x < x0; ++x) {
            p_next[x] = p_prev[x];
            c_next[x] = c_prev[x];
        }
        for (int x = x0; x < x1; ++x) {
            int q = x + shift;
            int lo = r_lo_h[base + x], hi = r_hi_h[base + x];
            int olo = o_lo_h[base + q] - shift, ohi = o_hi_h[base + q] - shift;
            lo = olo > lo ? olo : lo;
            hi = ohi < hi ? ohi : hi;
            p_next[x] = p_prev[x] + (row[hi] - row[lo]);
            c_next[x] = c_prev[x] + (hi - lo);
        }
        for (int x = x1; x < width; ++x) {
            p_next[x] = p_prev[x];
            c_next[x] = c_prev[x];
        }
    }
    for (int y = 0; y < height; ++y) {
        const size_t base = (size_t)y * width;
        const float *c = cost + base;
        float *o = out + base;
        for (int x = 0; x < x0; ++x) o[x] = c[x];
        for (int x = x0; x < x1; ++x) {
            int q = x + shift;
            int lo = r_lo_v[base + x], hi = r_hi_v[base + x];
            int olo = o_lo_v[base + q], ohi = o_hi_v[base + q];
            lo = olo > lo ? olo : lo;
            hi = ohi < hi ? ohi : hi;
            double s = prefix[(size_t)hi * width + x] - prefix[(size_t)lo * width + x];
            int32_t n = counts[(size_t)hi * width + x] - counts[(size_t)lo * width + x];
            o[x] = (float)(s / (double)n);
        }
        for (int x = x1; x < width; ++x) o[x] = c[x];
    }
}

/* arms_ref / arms_other: int32 (B, 4, H, W) = [lo_h, hi_h, lo_v, hi_v]. Returns 0, or 1 when a work buffer could
 * not be allocated. */
int sl_cbca(const float *cost, float *out, const int32_t *arms_ref, const int32_t *arms_other, int batch,
            int n_disp, int height, int width, int direction, int threads) {
    const size_t plane = (size_t)height * width;
    int failed = 0;
#pragma omp parallel num_threads(threads)
    {
        double *prefix = malloc(sizeof(double) * (plane + width));
        int32_t *counts = malloc(sizeof(int32_t) * (plane + width));
        double *row = malloc(sizeof(double) * (width + 1));
        if (team_allocated(prefix != NULL && counts != NULL && row != NULL, &failed)) {
#pragma omp for schedule(dynamic, 1)
            for (long t = 0; t < (long)batch * n_disp; ++t) {
                long b = t / n_disp;
                int d = (int)(t % n_disp);
                const int32_t *r = arms_ref + b * 4 * plane, *o = arms_other + b * 4 * plane;
                aggregate_plane(cost + t * plane, out + t * plane, r, r + plane, r + 2 * plane, r + 3 * plane, o,
                                o + plane, o + 2 * plane, o + 3 * plane, height, width, d * direction, prefix,
                                counts, row);
            }
        }
        free(prefix);
        free(counts);
        free(row);
    }
    return failed;
}
