/* Replays a recorded pump-flow trace through lvadcore-rt, as firmware would call it: one
 * lvad_rt_step per 200 Hz sample, the hand-over to the controller at the trace's start sample.
 *
 * Trace (text): a header line "lvadcore-trace 1 <n> <start> <speed_rpm> <target_mmhg>", then n
 * lines of one flow sample each (L/min, printed so that it reads back as the same float).
 * Output: one line per sample from the start, "<i> <speed_rpm %.9g> <mode>", then a status line.
 *
 *   gcc -O2 -std=c11 -I rust/rt/include -I MODEL_DIR replay.c MODEL_DIR/lvadcore_model.c \
 *       target/firmware/liblvadcore_rt.a -o replay && ./replay trace.txt
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "lvadcore_model.h"
#include "lvadcore_rt.h"

static LvadRtState state; /* static: 32 KiB is too much for many stacks */

static int fail(const char *what, int32_t rc) {
    fprintf(stderr, "replay: %s: %d (%s)\n", what, (int)rc, lvad_rt_strerror(rc));
    return 1;
}

int main(int argc, char **argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: %s TRACE\n", argv[0]);
        return 2;
    }
    FILE *f = fopen(argv[1], "r");
    if (!f) {
        perror(argv[1]);
        return 2;
    }
    unsigned long n, start;
    float speed, target;
    if (fscanf(f, "lvadcore-trace 1 %lu %lu %f %f", &n, &start, &speed, &target) != 4) {
        fprintf(stderr, "replay: %s: not a trace\n", argv[1]);
        return 2;
    }
    LvadRtConfig cfg;
    int32_t rc = lvad_rt_config_default(&cfg);
    if (rc != LVAD_RT_OK) return fail("config", rc);
    /* The runtime refuses what it must: stepping before init. */
    LvadRtOutput out;
    if (lvad_rt_step(&state, 5.0f, &out) != LVAD_RT_E_NOT_INITIALISED) return fail("step before init", -100);
    rc = lvad_rt_init(&state, &cfg, &lvad_model);
    if (rc != LVAD_RT_OK) return fail("init", rc);
    for (unsigned long i = 0; i < n; i++) {
        float q;
        if (fscanf(f, "%f", &q) != 1) {
            fprintf(stderr, "replay: sample %lu missing\n", i);
            return 2;
        }
        if (i == start) {
            rc = lvad_rt_start(&state, speed, target, NAN, NAN);
            if (rc != LVAD_RT_OK) return fail("start", rc);
        }
        rc = lvad_rt_step(&state, q, &out);
        if (rc < 0) return fail("step", rc);
        if (i >= start) printf("%lu %.9g %u\n", i, (double)out.speed_rpm, (unsigned)out.mode);
    }
    fclose(f);
    LvadRtStatus st;
    rc = lvad_rt_status(&state, &st);
    if (rc != LVAD_RT_OK) return fail("status", rc);
    printf("status samples %llu estimates %llu mode_changes %llu crc32 0x%08X state_bytes %u\n",
           (unsigned long long)st.samples, (unsigned long long)st.estimates,
           (unsigned long long)st.mode_changes, (unsigned)st.model_crc32, (unsigned)st.state_bytes);
    return 0;
}
