/* The runtime's cost per sample, measured as firmware calls it (benchmarks/embedded.py runs this).
 *
 *   cost TRACE FIRST COUNT SINGLES FLAGS [COLUMNS]
 *
 * COLUMNS (default 0) is the configuration's cnn_columns_per_sample: with N >= 12 each estimate is
 * spread over the samples after its peak, and the steps that do that work are the ones to count
 * alone (SINGLES large enough to cover some beats).
 * Replays TRACE like replay.c. Run natively, it finds the steps that end a CNN estimate and writes
 * their flags to FLAGS (and measures the stack). Run again under valgrind --tool=callgrind
 * --collect-atstart=no with the same arguments, it reads FLAGS and collects the instructions of the
 * lvad_rt_step calls from sample FIRST to FIRST+COUNT-1 are collected: each CNN step and each of
 * the first SINGLES steps alone (one dump each), the others added up between dumps. Outside
 * valgrind the client requests do nothing. It also measures the deepest stack any step used: before each step
 * paint() fills a region below the caller's frame with a pattern, after it scan() finds how far
 * the step's frames overwrote it (both functions have the same frame, so they see the same bytes).
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include <valgrind/callgrind.h>

#include "lvadcore_model.h"
#include "lvadcore_rt.h"

#define PAINT (256 * 1024)

/* The uninitialised read is the point: scan() reads what the step left in the painted bytes. */
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wunused-but-set-variable"

static LvadRtState state;

__attribute__((noinline)) static void paint(void) {
    volatile uint8_t a[PAINT];
    for (size_t i = 0; i < PAINT; i++) a[i] = 0xA5;
}

__attribute__((noinline)) static size_t scan(void) {
    volatile uint8_t a[PAINT];
    size_t i = 0;
    while (i < PAINT && a[i] == 0xA5) i++;
    return PAINT - i;
}

static FILE *trace;
static unsigned long n, start;
static uint32_t columns;
static float speed, target;

/* One pass over the trace from a fresh state. `est` (pass 1) records which steps ended a CNN
 * estimate; with `measure` (pass 2) the steps of [first, first + count) are collected as the header
 * says, and each dump is described on stdout in order: "one <i>", "cnn <i>" or "acc <steps>". */
static int pass(uint8_t *est, int measure, unsigned long first, unsigned long count, unsigned long singles,
                size_t *deepest) {
    LvadRtConfig cfg;
    lvad_rt_config_default(&cfg);
    cfg.cnn_columns_per_sample = columns;
    if (lvad_rt_init(&state, &cfg, &lvad_model) != LVAD_RT_OK) return 1;
    rewind(trace);
    if (fscanf(trace, "lvadcore-trace 1 %lu %lu %f %f", &n, &start, &speed, &target) != 4) return 2;
    LvadRtOutput out;
    unsigned long acc = 0;
    for (unsigned long i = 0; i < n; i++) {
        float q;
        if (fscanf(trace, "%f", &q) != 1) return 2;
        if (i == start && lvad_rt_start(&state, speed, target, NAN, NAN) != LVAD_RT_OK) return 1;
        int in = measure && i >= first && i < first + count;
        int alone = in && (est[i] || i < first + singles);
        if (alone && acc > 0) {
            CALLGRIND_DUMP_STATS;
            printf("acc %lu\n", acc);
            acc = 0;
        }
        paint();
        if (in) CALLGRIND_TOGGLE_COLLECT;
        int32_t rc = lvad_rt_step(&state, q, &out);
        if (in) CALLGRIND_TOGGLE_COLLECT;
        size_t used = scan();
        if (used > *deepest) *deepest = used;
        if (rc < 0) return 1;
        if (alone) {
            CALLGRIND_DUMP_STATS;
            printf("%s %lu\n", est[i] ? "cnn" : "one", i);
        } else if (in) {
            acc++;
        }
        if (!measure) est[i] = (uint8_t)out.new_estimate;
    }
    if (acc > 0) {
        CALLGRIND_DUMP_STATS;
        printf("acc %lu\n", acc);
    }
    return 0;
}

int main(int argc, char **argv) {
    if (argc != 6 && argc != 7) {
        fprintf(stderr, "usage: %s TRACE FIRST COUNT SINGLES FLAGS [COLUMNS]\n", argv[0]);
        return 2;
    }
    columns = argc == 7 ? (uint32_t)strtoul(argv[6], NULL, 10) : 0;
    trace = fopen(argv[1], "r");
    unsigned long first = strtoul(argv[2], NULL, 10), count = strtoul(argv[3], NULL, 10);
    unsigned long singles = strtoul(argv[4], NULL, 10);
    if (!trace || fscanf(trace, "lvadcore-trace 1 %lu %lu %f %f", &n, &start, &speed, &target) != 4) return 2;
    uint8_t *est = calloc(n, 1);
    size_t deepest = 0;
    paint();
    size_t baseline = scan(); /* what paint/scan themselves leave: subtracted below */
    int rc;
    if (!RUNNING_ON_VALGRIND) {
        /* Natively: find the CNN steps (and the stack depth), write their flags to FLAGS. */
        rc = pass(est, 0, 0, 0, 0, &deepest);
        FILE *o = fopen(argv[5], "wb");
        if (rc != 0 || !o || fwrite(est, 1, n, o) != n) return 1;
        fclose(o);
    } else {
        FILE *i = fopen(argv[5], "rb");
        if (!i || fread(est, 1, n, i) != n) return 1;
        fclose(i);
        rc = pass(est, 1, first, count, singles, &deepest);
        if (rc != 0) return rc;
    }
    LvadRtStatus st;
    lvad_rt_status(&state, &st);
    printf("stack_bytes %zu state_bytes %u estimates %llu\n", deepest > baseline ? deepest - baseline : 0,
           (unsigned)st.state_bytes, (unsigned long long)st.estimates);
    free(est);
    return 0;
}
