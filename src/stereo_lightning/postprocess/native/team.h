/* The OpenMP idiom shared by the kernels: every thread of a parallel team allocates its own scratch memory, and
 * the team does the work only when all of them got it (a failed allocation anywhere makes the kernel return 1,
 * which the Python side turns into a MemoryError, instead of crashing). */
#ifndef STEREO_LIGHTNING_TEAM_H
#define STEREO_LIGHTNING_TEAM_H

/* Called by every thread of the team once its allocations are done (`allocated`: whether they all succeeded):
 * records a failure in the team's shared `*failed`, waits for the whole team, and returns whether every thread's
 * allocations succeeded (the barrier makes every thread's write visible before the read). */
static inline int team_allocated(int allocated, int *failed) {
    if (!allocated) {
#pragma omp atomic write
        *failed = 1;
    }
#pragma omp barrier
    return !*failed;
}

#endif
