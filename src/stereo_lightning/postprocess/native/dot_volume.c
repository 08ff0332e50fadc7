/*
 * The left-reference dot-product cost volume of the fast networks in one OpenMP region, the native kernel of
 * stereo_lightning.models.cost_volume.dot_product_left_volume (and of the left half of dot_product_cost_volume):
 *
 *   C_L[b, d, y, x] = -<u_L(b, y, x), u_R(b, y, x - d)>   for x >= d,   invalid otherwise,
 *
 * from float32 channels-last descriptor rows (B, H, W, F), into a contiguous (B, D, H, W) volume of float32 or
 * float16 storage. One task per image row (dynamic schedule): the row's two (W, F) descriptor slabs are
 * transposed into (F, W) buffers (the right one with zero columns in front, so x - d never leaves the buffer),
 * then for each block of XB columns and DB = 8 disparities the XB x DB products accumulate over the F channels
 * in eight vector registers (one load of the left block, eight unaligned loads of the right and eight fused
 * multiply-adds per channel; XB = 16 floats with AVX-512, 8 with AVX2 + FMA, chosen at build time by
 * -march=native; elsewhere a plain C loop of separate products and sums). float16 storage is converted with the
 * vector instructions (round to nearest even, as torch's conversion). The channels are summed in the order
 * 0, 1, ..., F - 1 in float32; the matrix products of the tensor code may sum in another order or without fused
 * multiply-adds, so the two agree within float32 rounding.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "team.h"

typedef _Float16 half;

#if defined(__AVX512F__)
#include <immintrin.h>
#define XB 16 /* columns per block: one vector */
typedef __m512 vec;
#define VZERO() _mm512_setzero_ps()
#define VLOAD(p) _mm512_loadu_ps(p)
#define VFMA(a, b, c) _mm512_fmadd_ps(a, b, c)
#define VNEG_STORE(p, v) _mm512_storeu_ps(p, _mm512_sub_ps(_mm512_setzero_ps(), v))
#define VNEG_STORE_HALF(p, v) \
    _mm256_storeu_si256((__m256i *)(p), _mm512_cvtps_ph(_mm512_sub_ps(_mm512_setzero_ps(), v), _MM_FROUND_TO_NEAREST_INT))
#define HAVE_VEC 1
#elif defined(__AVX2__) && defined(__FMA__) && defined(__F16C__)
#include <immintrin.h>
#define XB 8
typedef __m256 vec;
#define VZERO() _mm256_setzero_ps()
#define VLOAD(p) _mm256_loadu_ps(p)
#define VFMA(a, b, c) _mm256_fmadd_ps(a, b, c)
#define VNEG_STORE(p, v) _mm256_storeu_ps(p, _mm256_sub_ps(_mm256_setzero_ps(), v))
#define VNEG_STORE_HALF(p, v) \
    _mm_storeu_si128((__m128i *)(p), _mm256_cvtps_ph(_mm256_sub_ps(_mm256_setzero_ps(), v), _MM_FROUND_TO_NEAREST_INT))
#define HAVE_VEC 1
#else
#define XB 8
#define HAVE_VEC 0
#endif
#define DB 8 /* disparities per block: DB accumulators of XB floats stay in registers */

static inline size_t round_up(size_t n, size_t m) { return (n + m - 1) / m * m; }

/* (W, F) rows -> (F, stride) columns at offset `at` of each channel row. */
static void transpose_row(float *restrict dst, const float *restrict src, int width, int nf, size_t stride,
                          size_t at) {
    for (int x0 = 0; x0 < width; x0 += 16)
        for (int c0 = 0; c0 < nf; c0 += 16) {
            int x1 = x0 + 16 < width ? x0 + 16 : width, c1 = c0 + 16 < nf ? c0 + 16 : nf;
            for (int x = x0; x < x1; ++x)
                for (int c = c0; c < c1; ++c) dst[(size_t)c * stride + at + x] = src[(size_t)x * nf + c];
        }
}

/* -sums[0..n) of plane d's block at x0 into out (entries x < d get `invalid`), element by element. */
static void store_partial(void *out, int is_half, size_t at, const float *restrict sums, int x0, int d, int n,
                          float invalid) {
    for (int j = 0; j < n; ++j) {
        float v = x0 + j >= d ? -sums[j] : invalid;
        if (is_half)
            ((half *)out)[at + j] = (half)v;
        else
            ((float *)out)[at + j] = v;
    }
}

/* One image row: lt is (F, wp) (columns 0..W-1 used), rt is (F, pad + wp) with the right column m at pad + m
 * (pad >= D + DB zero columns in front: the last disparity block may read up to D + DB - 2 columns before 0). */
static void row_volume(const float *restrict lt, const float *restrict rt, void *out, int is_half, size_t base,
                       int n_disp, int height, int width, int nf, size_t wp, size_t pad, float invalid) {
    const size_t rs = pad + wp, plane = (size_t)height * width;
    float sums[DB][XB];
    for (int x0 = 0; x0 < width; x0 += XB) {
        const int nx = width - x0 < XB ? width - x0 : XB;
        /* disparities d > x0 + nx - 1 have no valid column in this block */
        const int d_end = n_disp < x0 + nx ? n_disp : x0 + nx;
        for (int d0 = 0; d0 < d_end; d0 += DB) {
            const float *lp = lt + x0;
            const float *rp = rt + pad + x0 - d0; /* right column x0 - d0 */
            const int nd = d_end - d0 < DB ? d_end - d0 : DB;
#if HAVE_VEC
            vec a0 = VZERO(), a1 = VZERO(), a2 = VZERO(), a3 = VZERO();
            vec a4 = VZERO(), a5 = VZERO(), a6 = VZERO(), a7 = VZERO();
            for (int c = 0; c < nf; ++c) {
                const vec l = VLOAD(lp + (size_t)c * wp);
                const float *r = rp + (size_t)c * rs;
                a0 = VFMA(l, VLOAD(r), a0);
                a1 = VFMA(l, VLOAD(r - 1), a1);
                a2 = VFMA(l, VLOAD(r - 2), a2);
                a3 = VFMA(l, VLOAD(r - 3), a3);
                a4 = VFMA(l, VLOAD(r - 4), a4);
                a5 = VFMA(l, VLOAD(r - 5), a5);
                a6 = VFMA(l, VLOAD(r - 6), a6);
                a7 = VFMA(l, VLOAD(r - 7), a7);
            }
            const vec acc[DB] = {a0, a1, a2, a3, a4, a5, a6, a7};
            for (int k = 0; k < nd; ++k) {
                const int d = d0 + k;
                const size_t at = base + (size_t)d * plane + x0;
                if (nx == XB && x0 >= d) {
                    if (is_half)
                        VNEG_STORE_HALF((half *)out + at, acc[k]);
                    else
                        VNEG_STORE((float *)out + at, acc[k]);
                } else {
                    memcpy(sums[k], &acc[k], sizeof(float) * XB);
                    store_partial(out, is_half, at, sums[k], x0, d, nx, invalid);
                }
            }
#else
            for (int k = 0; k < DB; ++k)
                for (int j = 0; j < XB; ++j) sums[k][j] = 0.0f;
            for (int c = 0; c < nf; ++c) {
                const float *l = lp + (size_t)c * wp;
                const float *r = rp + (size_t)c * rs;
                for (int k = 0; k < DB; ++k)
                    for (int j = 0; j < XB; ++j) sums[k][j] += l[j] * r[j - k];
            }
            for (int k = 0; k < nd; ++k)
                store_partial(out, is_half, base + (size_t)(d0 + k) * plane + x0, sums[k], x0, d0 + k, nx, invalid);
#endif
        }
        /* the planes without a valid column in this block */
        for (int d = d_end; d < n_disp; ++d) {
            const size_t at = base + (size_t)d * plane + x0;
            for (int j = 0; j < nx; ++j) {
                if (is_half)
                    ((half *)out)[at + j] = (half)invalid;
                else
                    ((float *)out)[at + j] = invalid;
            }
        }
    }
}

/* Returns 0 on success, 1 when a work buffer could not be allocated. */
int sl_dot_left_volume(const float *left, const float *right, void *out, int is_half, int batch, int n_disp,
                       int height, int width, int nf, float invalid, int threads) {
    const size_t wp = round_up((size_t)width, XB) + XB; /* slack: a block's loads may run past column W - 1 */
    const size_t pad = round_up((size_t)n_disp + DB, XB);
    const size_t lsize = (size_t)nf * wp, rsize = (size_t)nf * (pad + wp);
    const size_t plane = (size_t)height * width;
    int failed = 0;
#pragma omp parallel num_threads(threads)
    {
        float *buf = malloc(sizeof(float) * (lsize + rsize));
        if (team_allocated(buf != NULL, &failed)) {
            float *lt = buf, *rt = buf + lsize;
            memset(buf, 0, sizeof(float) * (lsize + rsize)); /* zero columns: pads and slack */
#pragma omp for schedule(dynamic, 2)
            for (long t = 0; t < (long)batch * height; ++t) {
                long b = t / height, y = t % height;
                const size_t row = ((size_t)b * height + (size_t)y) * width * nf;
                transpose_row(lt, left + row, width, nf, wp, 0);
                transpose_row(rt, right + row, width, nf, pad + wp, pad);
                row_volume(lt, rt, out, is_half, (size_t)b * n_disp * plane + (size_t)y * width, n_disp, height,
                           width, nf, wp, pad, invalid);
            }
        }
        free(buf);
    }
    return failed;
}
