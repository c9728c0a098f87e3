/*
 * pb_cmst_pair.c - both control steps on the same inputs; see pb_cmst_pair.h.
 */
#include "pb_cmst_pair.h"

#include <string.h>

#include "pb_cmst_crc32.h"
#include "pb_cmst_timing.h"
#include "pb_design.h"

#define RECORD_BYTES (15u * PB_WHEELS)

typedef void (*step_fn)(pb_ctrl_q_t *S, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS],
                        int16_t v_ref, int16_t tau[PB_WHEELS]);

static const step_fn steps[2] = {pb_ctrl_step_q, pb_ctrl_step_design_q};

void pb_cmst_pair_init(pb_cmst_pair_t *p)
{
    const pb_ctrl_coeffs_q_t c = PB_CTRL_COEFFS_INIT;
    memset(p, 0, sizeof *p);
    for (unsigned v = 0u; v < 2u; ++v) {
        pb_ctrl_init_q(&p->ctrl[v], &c);
        p->r.ticks_min[v] = UINT32_MAX;
    }
    p->r.first_mismatch = PB_CMST_NO_MISMATCH;
}

void pb_cmst_pair_reset(pb_cmst_pair_t *p)
{
    pb_ctrl_reset_q(&p->ctrl[PB_CMST_GENERIC]);
    pb_ctrl_reset_q(&p->ctrl[PB_CMST_DESIGN]);
}

void pb_cmst_pair_load(pb_cmst_pair_t *p, const pb_wheel_state_q_t w[PB_WHEELS])
{
    for (unsigned v = 0u; v < 2u; ++v) {
        memcpy(p->ctrl[v].w, w, sizeof p->ctrl[v].w);
        p->ctrl[v].primed = 1u;
        p->ctrl[v].flags = 0u;
    }
}

static uint8_t *put16(uint8_t *b, int32_t v)
{
    const uint32_t u = (uint32_t)v;
    b[0] = (uint8_t)u;
    b[1] = (uint8_t)(u >> 8);
    return b + 2;
}

static uint8_t *put32(uint8_t *b, int32_t v)
{
    const uint32_t u = (uint32_t)v;
    b[0] = (uint8_t)u;
    b[1] = (uint8_t)(u >> 8);
    b[2] = (uint8_t)(u >> 16);
    b[3] = (uint8_t)(u >> 24);
    return b + 4;
}

/* The step's record (pb_cmst_pair.h): torques and memory, little-endian. */
static void record(const pb_ctrl_q_t *S, const int16_t tau[PB_WHEELS], uint8_t out[RECORD_BYTES])
{
    uint8_t *b = out;
    for (unsigned i = 0u; i < PB_WHEELS; ++i) {
        const pb_wheel_state_q_t *w = &S->w[i];
        b = put16(b, tau[i]);
        b = put32(b, w->integ);
        b = put32(b, w->deriv);
        b = put16(b, w->omega_prev);
        b = put16(b, w->v_ref_prev);
        *b++ = (uint8_t)w->sat_prev;
    }
}

void pb_cmst_pair_step(pb_cmst_pair_t *p, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS],
                       int16_t v_ref)
{
    uint8_t rec[2][RECORD_BYTES];
    pb_cmst_result_t *r = &p->r;

    for (unsigned v = 0u; v < 2u; ++v) {
        int16_t tau[PB_WHEELS];
        uint32_t t;
        PB_CMST_TIMED(t, steps[v](&p->ctrl[v], x, omega, v_ref, tau));
        r->ticks_min[v] = (t < r->ticks_min[v]) ? t : r->ticks_min[v];
        r->ticks_max[v] = (t > r->ticks_max[v]) ? t : r->ticks_max[v];
        r->ticks_sum[v] += t;
        record(&p->ctrl[v], tau, rec[v]);
        r->crc[v] = pb_cmst_crc32(r->crc[v], rec[v], RECORD_BYTES);
    }
    if (memcmp(rec[0], rec[1], RECORD_BYTES) != 0 || p->ctrl[0].flags != p->ctrl[1].flags ||
        p->ctrl[0].primed != p->ctrl[1].primed) {
        if (r->mismatches == 0u) {
            r->first_mismatch = r->steps;
        }
        ++r->mismatches;
    }
    ++r->steps;
}
