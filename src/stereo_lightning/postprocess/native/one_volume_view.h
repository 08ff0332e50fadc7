/*
 * The raw left volume of the one-volume SGM kernels (sgm_one_volume.c: float32 arithmetic, sgm_int16.c: int16)
 * and its reads through the border index map of both views (the map is in the header of sgm_one_volume.c).
 */
#ifndef STEREO_LIGHTNING_ONE_VOLUME_VIEW_H
#define STEREO_LIGHTNING_ONE_VOLUME_VIEW_H

#include <stddef.h>
#include <string.h>

#include "sgm_common.h"

typedef _Float16 half;

typedef struct {
    const void *cost;
    void *acc;
    int is_half, n_disp, height, width, direction, border;
    float invalid;
} volume_view;

/* n contiguous storage values from element index i on, converted to float32. */
static inline void load_run(float *restrict dst, const void *src, int is_half, size_t i, int n) {
    if (is_half) {
        half_to_float(dst, (const unsigned short *)src + i, (size_t)n);
    } else {
        memcpy(dst, (const float *)src + i, sizeof(float) * (size_t)n);
    }
}

static inline float load_one(const void *src, int is_half, size_t i) {
    return is_half ? (float)((const half *)src + i)[0] : ((const float *)src)[i];
}

static inline void store_run(void *dst, int is_half, size_t i, const float *restrict src, int n) {
    if (is_half) {
        float_to_half((unsigned short *)dst + i, src, (size_t)n);
    } else {
        memcpy((float *)dst + i, src, sizeof(float) * (size_t)n);
    }
}

/* Columns x0 .. x0 + nx - 1 of the view's plane d, row y (batch offset base), through the border index map. */
static void load_view_row(float *restrict dst, const volume_view *v, size_t base, int d, int y, int x0, int nx) {
    const int w = v->width, n = v->border;
    const size_t row = base + ((size_t)d * v->height + y) * w;
    if (v->direction < 0) {
        int last = w - n - 1; /* columns >= W - n repeat column W - n - 1 */
        int run = last + 1 - x0;
        run = run < 0 ? 0 : (run > nx ? nx : run);
        load_run(dst, v->cost, v->is_half, row + x0, run);
        if (run < nx) {
            float fill = load_one(v->cost, v->is_half, row + last);
            for (int j = run; j < nx; ++j) dst[j] = fill;
        }
        return;
    }
    int j = 0;
    if (x0 < n) { /* columns < n repeat column n */
        int end = n - x0 < nx ? n - x0 : nx;
        float fill = n + d < w ? load_one(v->cost, v->is_half, row + n + d) : v->invalid;
        for (; j < end; ++j) dst[j] = fill;
    }
    /* column x reads x + d while it is inside the image */
    int stop = w - d - x0; /* first j with x0 + j + d >= W */
    stop = stop < j ? j : (stop > nx ? nx : stop);
    if (stop > j) load_run(dst + j, v->cost, v->is_half, row + (size_t)(x0 + j + d), stop - j);
    for (j = stop; j < nx; ++j) dst[j] = v->invalid;
}

#endif
