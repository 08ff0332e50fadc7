/*
 * The recursion step and penalties shared by the SGM kernels (sgm.c: one volume per view, float32;
 * sgm_one_volume.c: both views from the left volume, float32 or float16 storage). The rules are in the docstring
 * of stereo_lightning.postprocess.sgm.
 */
#ifndef STEREO_LIGHTNING_SGM_COMMON_H
#define STEREO_LIGHTNING_SGM_COMMON_H

#include <stddef.h>
#if defined(__F16C__) || defined(__AVX512F__)
#include <immintrin.h>
#endif

#define OUT_OF_BOUNDS_GRADIENT 10.0f
/* The vertical paths run over tiles of at most TILE columns (the stride of their (D, TILE) state rows). Wide
 * tiles matter: each row step touches every disparity plane once, and a run of 2 x TILE bytes per plane (float16)
 * is what the prefetchers get to work with (one view of a KITTI-size volume, one thread: 64 columns 1.21 s,
 * 128 columns 1.09 s, 256 columns 0.96 s). */
#define TILE 256

/* Columns per vertical task: the widest multiple of 16 up to TILE that splits width into a multiple of threads
 * tasks of near-equal width (1242 columns: 5 tasks of 256 at one thread, 6 of 208 at two). */
static inline int tile_span(int width, int threads) {
    int tasks = (width + TILE - 1) / TILE;
    if (threads > 1) tasks = (tasks + threads - 1) / threads * threads;
    int span = ((width + tasks - 1) / tasks + 15) / 16 * 16;
    return span < 16 ? 16 : (span > TILE ? TILE : span);
}

typedef struct {
    float tau, p2, c0, p2_both;
} penalties;

/* P2 for reference gradient d1 and other-image gradient d2 (the table of the module docstring), branch-free. */
static inline float p2_of(const penalties *pen, float d1, float d2) {
    float below = d2 < pen->tau ? pen->p2 : pen->c0;
    float above = d2 > pen->tau ? pen->p2_both : pen->c0;
    return d1 < pen->tau ? below : (d1 > pen->tau ? above : pen->c0);
}

/* One horizontal step over D contiguous disparities:
 *   cur[d] = cost[d] + min(a[d], a[d-1] + k P2[d], a[d+1] + k P2[d], P2[d]),  a = prev - min(prev),
 * with P2[d] from the reference gradient d1 and the other image's gradient g[d * direction]; then
 * acc[d] = 0.25 cur[d] (first pass) or acc[d] += 0.25 cur[d]. Rows of a few hundred floats: all in L1. */
static inline __attribute__((always_inline)) void h_one(float *restrict cur, const float *restrict prev,
                                                        const float *restrict cost, float *restrict acc,
                                                        const float *g, int direction, const penalties *pen,
                                                        float d1, float low, float k, int d, int lo, int hi,
                                                        int first) {
    float p = p2_of(pen, d1, g[d * direction]);
    float a = prev[d] - low;
    float best = a < p ? a : p;
    if (lo) {
        float t = (prev[d - 1] - low) + k * p;
        best = t < best ? t : best;
    }
    if (hi) {
        float t = (prev[d + 1] - low) + k * p;
        best = t < best ? t : best;
    }
    float v = cost[d] + best;
    cur[d] = v;
    acc[d] = first ? 0.25f * v : acc[d] + 0.25f * v;
}

/* One disparity row of a vertical step over the TILE columns of a tile (the formula of h_one, with the tile's
 * state rows prev / cur of stride TILE):
 *   cv[j] = src[j] + min(a[j], a_lo[j] + k_lo P2[j], a_hi[j] + k_hi P2[j], P2[j]),  a = pv - low,
 * where a_lo / a_hi are the rows of disparity d - 1 / d + 1 (present when lo / hi). */
static inline __attribute__((always_inline)) void v_row(float *restrict cv, const float *restrict pv,
                                                        const float *restrict src, const float *restrict low,
                                                        const float *restrict d1, const float *g,
                                                        const penalties *pen, float k_lo, float k_hi, int nx, int lo,
                                                        int hi) {
#pragma omp simd
    for (int j = 0; j < nx; ++j) {
        float p = p2_of(pen, d1[j], g[j]);
        float a = pv[j] - low[j];
        float best = a < p ? a : p;
        if (lo) {
            float t = (pv[j - TILE] - low[j]) + k_lo * p;
            best = t < best ? t : best;
        }
        if (hi) {
            float t = (pv[j + TILE] - low[j]) + k_hi * p;
            best = t < best ? t : best;
        }
        cv[j] = src[j] + best;
    }
}

/* n float16 values (IEEE binary16 bits) to float32, eight or sixteen at a time with F16C / AVX-512 (the compiler
 * does not vectorise the _Float16 conversion loop). Exact, as every float16 is a float32. */
static inline void half_to_float(float *restrict dst, const unsigned short *restrict src, size_t n) {
    size_t j = 0;
#if defined(__AVX512F__)
    for (; j + 16 <= n; j += 16)
        _mm512_storeu_ps(dst + j, _mm512_cvtph_ps(_mm256_loadu_si256((const __m256i *)(src + j))));
#endif
#if defined(__F16C__)
    for (; j + 8 <= n; j += 8) _mm256_storeu_ps(dst + j, _mm256_cvtph_ps(_mm_loadu_si128((const __m128i *)(src + j))));
#endif
    for (; j < n; ++j) dst[j] = (float)((const _Float16 *)src)[j];
}

/* n float32 values to float16 (round to nearest even, as the _Float16 conversion), vectorised likewise. */
static inline void float_to_half(unsigned short *restrict dst, const float *restrict src, size_t n) {
    size_t j = 0;
#if defined(__AVX512F__)
    for (; j + 16 <= n; j += 16)
        _mm256_storeu_si256((__m256i *)(dst + j), _mm512_cvtps_ph(_mm512_loadu_ps(src + j), _MM_FROUND_TO_NEAREST_INT));
#endif
#if defined(__F16C__)
    for (; j + 8 <= n; j += 8)
        _mm_storeu_si128((__m128i *)(dst + j), _mm256_cvtps_ph(_mm256_loadu_ps(src + j), _MM_FROUND_TO_NEAREST_INT));
#endif
    for (; j < n; ++j) ((_Float16 *)dst)[j] = (_Float16)src[j];
}

#endif
