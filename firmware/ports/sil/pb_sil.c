/*
 * pb_sil.c - SIL shared library; see pb_sil.h.
 */
#include "pb_sil.h"

#include <string.h>

#include "pb_app.h"
#include "pb_design.h"

static const pb_ctrl_coeffs_q_t design_coeffs = PB_CTRL_COEFFS_INIT;

uint32_t pb_sil_design_hash32(void)
{
    return PB_DESIGN_HASH32;
}

size_t pb_sil_ctrl_size(void)
{
    return sizeof(pb_ctrl_q_t);
}

size_t pb_sil_coeffs_size(void)
{
    return sizeof(pb_ctrl_coeffs_q_t);
}

void pb_sil_ctrl_init(void *ctrl)
{
    pb_ctrl_init_q((pb_ctrl_q_t *)ctrl, &design_coeffs);
}

void pb_sil_ctrl_init_coeffs(void *ctrl, const pb_ctrl_coeffs_q_t *coeffs)
{
    pb_ctrl_init_q((pb_ctrl_q_t *)ctrl, coeffs);
}

void pb_sil_ctrl_step(void *ctrl, const int16_t x[4], const int16_t omega[3], int16_t v_ref, int16_t tau[3])
{
    pb_ctrl_step_q((pb_ctrl_q_t *)ctrl, x, omega, v_ref, tau);
}

void pb_sil_ctrl_step_design(void *ctrl, const int16_t x[4], const int16_t omega[3], int16_t v_ref,
                             int16_t tau[3])
{
    pb_ctrl_step_design_q((pb_ctrl_q_t *)ctrl, x, omega, v_ref, tau);
}

void pb_sil_ctrl_set_wheel(void *ctrl, unsigned i, int32_t integ, int32_t deriv, int16_t omega_prev,
                           int16_t v_ref_prev, int8_t sat_prev)
{
    pb_ctrl_q_t *S = (pb_ctrl_q_t *)ctrl;
    if (i >= PB_WHEELS) {
        return;
    }
    S->w[i].integ = integ;
    S->w[i].deriv = deriv;
    S->w[i].omega_prev = omega_prev;
    S->w[i].v_ref_prev = v_ref_prev;
    S->w[i].sat_prev = sat_prev;
    S->primed = 1u;
}

void pb_sil_ctrl_get_wheel(const void *ctrl, unsigned i, int32_t *integ, int32_t *deriv, int16_t *omega_prev,
                           int16_t *v_ref_prev, int8_t *sat_prev)
{
    const pb_ctrl_q_t *S = (const pb_ctrl_q_t *)ctrl;
    if (i >= PB_WHEELS) {
        return;
    }
    *integ = S->w[i].integ;
    *deriv = S->w[i].deriv;
    *omega_prev = S->w[i].omega_prev;
    *v_ref_prev = S->w[i].v_ref_prev;
    *sat_prev = S->w[i].sat_prev;
}

uint8_t pb_sil_ctrl_flags(const void *ctrl)
{
    return ((const pb_ctrl_q_t *)ctrl)->flags;
}

size_t pb_sil_app_size(void)
{
    return sizeof(pb_app_t);
}

void pb_sil_app_init(void *app, int mode)
{
    pb_app_init((pb_app_t *)app, mode ? PB_RUN_REALTIME : PB_RUN_LOCKSTEP);
}

static unsigned copy_out(const pb_outbox_t *out, uint32_t *out_ids, uint8_t *out_lens, uint8_t *out_data)
{
    for (unsigned j = 0u; j < out->n; ++j) {
        out_ids[j] = out->msg[j].can_id;
        out_lens[j] = out->msg[j].len;
        memcpy(&out_data[8u * j], out->msg[j].data, 8u);
    }
    return out->n;
}

unsigned pb_sil_app_on_message(void *app, uint32_t can_id, const uint8_t *data, size_t len,
                               uint32_t *out_ids, uint8_t *out_lens, uint8_t *out_data)
{
    pb_msg_t in;
    pb_outbox_t out;
    memset(&in, 0, sizeof in);
    in.can_id = can_id;
    /* A message longer than a CAN data field keeps its true length so that
     * the application rejects it as BAD_LENGTH; only 8 bytes are copied. */
    in.len = (uint8_t)((len > 255u) ? 255u : len);
    memcpy(in.data, data, (len < 8u) ? len : 8u);
    out.n = 0u;
    pb_app_on_message((pb_app_t *)app, &in, &out);
    return copy_out(&out, out_ids, out_lens, out_data);
}

unsigned pb_sil_app_on_tick(void *app, uint32_t *out_ids, uint8_t *out_lens, uint8_t *out_data)
{
    pb_outbox_t out;
    out.n = 0u;
    pb_app_on_tick((pb_app_t *)app, &out);
    return copy_out(&out, out_ids, out_lens, out_data);
}
