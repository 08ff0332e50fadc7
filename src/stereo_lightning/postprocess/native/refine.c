/*
 * Disparity refinement filters on the CPU (float32), the native backend of
 * stereo_lightning.postprocess.disparity.gated_gaussian_filter and median_filter. Each call is one OpenMP region
 * with one task per image row (dynamic schedule), so a thread that the OS preempts does not hold the other ones
 * at a barrier: the tensor forms issue one whole-image op per window tap (thousands of short parallel regions).
 *
 * disp / out: contiguous (B, H, W) planes.
 */
#include <math.h>
#include <stdlib.h>

#include "team.h"

/*
 * Gated Gaussian: out(p) = D(p) + sum_q w(q - p) g (D(q) - D(p)) / sum_q w(q - p) g over the in-image q of the
 * (2r+1)^2 window, g = [|D(q) - D(p)| < threshold]. weights: (2r+1)^2 float32, row-major (dy, dx). The sums run in
 * the tap order of the tensor form (rows of the window, then columns), in float32.
 */
static void gated_row(const float *plane, float *out_row, int height, int width, int y, const float *weights,
                      int radius, float threshold, float *num, float *den) {
    const float *center = plane + (size_t)y * width;
    const int taps = 2 * radius + 1;
    for (int x = 0; x < width; ++x) {
        num[x] = 0.0f;
        den[x] = 0.0f;
    }
    for (int iy = 0; iy < taps; ++iy) {
        const int yy = y + iy - radius;
        if (yy < 0 || yy >= height) continue;
        const float *src = plane + (size_t)yy * width;
        for (int ix = 0; ix < taps; ++ix) {
            const float w = weights[iy * taps + ix];
            const int shift = ix - radius;
            const int x0 = shift < 0 ? -shift : 0;
            const int x1 = shift > 0 ? width - shift : width;
            const float *q = src + shift;
#pragma omp simd
            for (int x = x0; x < x1; ++x) {
                const float diff = q[x] - center[x];
                const float g = fabsf(diff) < threshold ? w : 0.0f;
                num[x] += g * diff;
                den[x] += g;
            }
        }
    }
    for (int x = 0; x < width; ++x) out_row[x] = center[x] + num[x] / den[x];
}

/* Returns 0 on success, 1 when a work buffer could not be allocated. */
int sl_gated_gaussian(const float *disp, float *out, int batch, int height, int width, const float *weights,
                      int radius, float threshold, int threads) {
    const size_t plane = (size_t)height * width;
    int failed = 0;
#pragma omp parallel num_threads(threads)
    {
        float *buf = malloc(sizeof(float) * 2 * (size_t)width);
        if (team_allocated(buf != NULL, &failed)) {
#pragma omp for schedule(dynamic, 2)
            for (long t = 0; t < (long)batch * height; ++t) {
                const long b = t / height, y = t % height;
                gated_row(disp + b * plane, out + b * plane + y * width, height, width, (int)y, weights, radius,
                          threshold, buf, buf + width);
            }
        }
        free(buf);
    }
    return failed;
}

/* Batcher's odd-even merge sort network of n (a power of two) keys: pairs (lo, hi) written to pairs; returns count. */
static int batcher_pairs(int n, int *pairs) {
    int count = 0;
    for (int p = 1; p < n; p <<= 1)
        for (int k = p; k >= 1; k >>= 1)
            for (int j = k % p; j + k < n; j += 2 * k)
                for (int i = 0; i < k && i + j + k < n; ++i)
                    if ((i + j) / (2 * p) == (i + j + k) / (2 * p)) {
                        pairs[2 * count] = i + j;
                        pairs[2 * count + 1] = i + j + k;
                        ++count;
                    }
    return count;
}

/* sorted(in-image window)[n / 2] of one pixel (the borders), by insertion sort. */
static float median_at(const float *plane, int height, int width, int y, int x, int radius, float *vals) {
    int n = 0;
    for (int yy = y - radius; yy <= y + radius; ++yy) {
        if (yy < 0 || yy >= height) continue;
        for (int xx = x - radius; xx <= x + radius; ++xx) {
            if (xx < 0 || xx >= width) continue;
            float v = plane[(size_t)yy * width + xx];
            int i = n++;
            while (i > 0 && vals[i - 1] > v) {
                vals[i] = vals[i - 1];
                --i;
            }
            vals[i] = v;
        }
    }
    return vals[n / 2];
}

/*
 * One output row of the size x size median. Interior pixels: the window's keys in rows of a (keys, W) buffer
 * (padded to a power of two with +inf) sorted by the comparator network, vectorised across the row; border pixels
 * (fewer in-image samples) by insertion sort.
 */
static void median_row(const float *plane, float *out_row, int height, int width, int y, int radius, int keys,
                       const int *pairs, int n_pairs, float *buf, float *vals) {
    const int size = 2 * radius + 1, n = size * size;
    const int x0 = radius, x1 = width - radius;
    const int interior_row = y >= radius && y < height - radius && x1 > x0;
    if (interior_row) {
        const int span = x1 - x0;
        for (int i = 0; i < keys; ++i) {
            float *row = buf + (size_t)i * span;
            if (i < n) {
                const float *src = plane + (size_t)(y + i / size - radius) * width + (i % size - radius) + x0;
                for (int x = 0; x < span; ++x) row[x] = src[x];
            } else {
                for (int x = 0; x < span; ++x) row[x] = INFINITY;
            }
        }
        for (int c = 0; c < n_pairs; ++c) {
            float *restrict a = buf + (size_t)pairs[2 * c] * span;
            float *restrict b = buf + (size_t)pairs[2 * c + 1] * span;
#pragma omp simd
            for (int x = 0; x < span; ++x) {
                const float u = a[x], v = b[x];
                a[x] = u < v ? u : v;
                b[x] = u < v ? v : u;
            }
        }
        const float *mid = buf + (size_t)(n / 2) * span;
        for (int x = 0; x < span; ++x) out_row[x0 + x] = mid[x];
    }
    for (int x = 0; x < width; ++x) {
        if (interior_row && x >= x0 && x < x1) continue;
        out_row[x] = median_at(plane, height, width, y, x, radius, vals);
    }
}

/* Returns 0 on success, 1 when a work buffer could not be allocated, 2 for a window over 256 keys. */
int sl_median(const float *disp, float *out, int batch, int height, int width, int size, int threads) {
    const int radius = size / 2, n = size * size;
    int keys = 1;
    while (keys < n) keys <<= 1;
    if (keys > 256) return 2;
    int *pairs = malloc(sizeof(int) * 2 * (size_t)keys * keys);
    if (pairs == NULL) return 1;
    const int n_pairs = batcher_pairs(keys, pairs);
    const size_t plane = (size_t)height * width;
    int failed = 0;
#pragma omp parallel num_threads(threads)
    {
        float *buf = malloc(sizeof(float) * ((size_t)keys * width + n));
        if (team_allocated(buf != NULL, &failed)) {
#pragma omp for schedule(dynamic, 4)
            for (long t = 0; t < (long)batch * height; ++t) {
                const long b = t / height, y = t % height;
                median_row(disp + b * plane, out + b * plane + y * width, height, width, (int)y, radius, keys, pairs,
                           n_pairs, buf, buf + (size_t)keys * width);
            }
        }
        free(buf);
    }
    free(pairs);
    return failed;
}

/*
 * Mismatch interpolation: every pixel labelled 1 (mismatch) takes sorted(values)[n / 2] of the first pixel whose
 * label is not 1 along each of the 16 directions (dx2, dy2: doubled steps), positions rounded half away from zero;
 * a walk that leaves the image contributes nothing, a pixel without any value keeps its own. Reads disp and labels,
 * writes out (a copy of disp for the other pixels). labels: int8 (B, H, W).
 */
int sl_mismatch(const float *disp, const signed char *labels, float *out, int batch, int height, int width,
                const int *dx2, const int *dy2, int n_dir, int threads) {
    const size_t plane = (size_t)height * width;
    if (n_dir > 64) return 2;
#pragma omp parallel for schedule(dynamic, 4) num_threads(threads)
    for (long t = 0; t < (long)batch * height; ++t) {
        const long b = t / height, y = t % height;
        const float *d = disp + b * plane;
        const signed char *lab = labels + b * plane;
        float *o = out + b * plane + y * width;
        float vals[64];
        for (int x = 0; x < width; ++x) {
            o[x] = d[y * width + x];
            if (lab[y * width + x] != 1) continue;
            int n = 0;
            for (int k = 0; k < n_dir; ++k) {
                for (long step = 1;; ++step) {
                    const long xi = lround(x + 0.5 * (double)(step * dx2[k]));
                    const long yi = lround(y + 0.5 * (double)(step * dy2[k]));
                    if (xi < 0 || xi >= width || yi < 0 || yi >= height) break;
                    if (lab[yi * width + xi] != 1) {
                        float v = d[yi * width + xi];
                        int i = n++;
                        while (i > 0 && vals[i - 1] > v) {
                            vals[i] = vals[i - 1];
                            --i;
                        }
                        vals[i] = v;
                        break;
                    }
                }
            }
            if (n > 0) o[x] = vals[n / 2];
        }
    }
    return 0;
}
