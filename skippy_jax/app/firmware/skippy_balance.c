/* skippy_balance.c: see skippy_balance.h. Line for line skippy.control.balance_controller's
 * init and update with latency_on = "torso", q10_source = "hip", observer and observer_aligned on,
 * ankle_rate on (the configuration the export checks). */
#include <math.h>

#include "skippy_balance.h"
#include "skippy_design.h"
#include "skippy_ff.h"
#include "skippy_law.h"

#define H_ SKIPPY_SIM_CONTROL_DT

static void pack(const skippy_meas_t *m, float z[SKIPPY_BALANCE_NS])
{
    z[0] = m->q4;
    z[1] = m->q5;
    z[2] = m->q10_hip;
    z[3] = m->q67;
    z[4] = m->q4d;
    z[5] = m->q5d;
    z[6] = m->q10d_hip;
    z[7] = m->q67d;
    z[8] = m->q10d_hip;
}

static void law(float q4, float q5, float q10, float q4d, float q10d, float q5d, float u, float bias,
                skippy_law_out_t *o)
{
    const float y[2] = {q4, q10}, yd[2] = {q4d, q10d};
    skippy_control_law(y, yd, q5, q5d, u, bias, o);
}

static float bumpless(float force, float nutd)
{
    return nutd + force / SKIPPY_CTRL_SERVO_STIFFNESS;
}

void skippy_balance_init(skippy_balance_t *s, const skippy_meas_t *m, float u0, float cxo0, int settled,
                         float cx_offset)
{
    skippy_law_out_t o;
    float z[SKIPPY_BALANCE_NS], bias = -cxo0;
    int i, k;
    if (settled) { /* the observer's fixed point at rest: c_xo = the law's c_x there with the offset */
        law(m->q4, m->q5, m->q10_hip, m->q4d, m->q10d_hip, m->q5d, u0, cx_offset, &o);
        cxo0 = o.cx;
        bias = cx_offset - cxo0;
    }
    law(m->q4, m->q5, m->q10_hip, m->q4d, m->q10d_hip, m->q5d, u0, bias, &o);
    pack(m, z);
    for (k = 0; k < SKIPPY_BALANCE_NBUF; ++k)
        for (i = 0; i < SKIPPY_BALANCE_NS; ++i) s->buf[k][i] = z[i];
    s->idx = 0;
    s->lp_y = s->lp_x = cxo0;
    s->L_prev = o.L;
    s->cxo = cxo0;
    s->qd_cmd = bumpless(o.force, m->nutd);
    s->n = 0;
    skippy_spring_ff_init(&s->ff, o.force);
}

void skippy_balance_step(skippy_balance_t *s, const skippy_meas_t *m, float u, float cx_offset, int active,
                         int restart, skippy_balance_out_t *out)
{
    const float g = SKIPPY_SIM_GRAVITY;
    skippy_law_out_t ob, o;
    float x[SKIPPY_BALANCE_NS], z[SKIPPY_BALANCE_NS], q4, q4d, cxo_new, qdd, F_restart, qd, w_cmd;
    int i, act;
    /* the IMU's latency: the sensor vector SKIPPY_CTRL_BAL_DELAY_N periods ago */
    pack(m, x);
#if SKIPPY_CTRL_BAL_DELAY_N > 0
    for (i = 0; i < SKIPPY_BALANCE_NS; ++i) {
        z[i] = s->buf[s->idx][i];
        s->buf[s->idx][i] = x[i];
    }
    s->idx = (s->idx + 1) % SKIPPY_CTRL_BAL_DELAY_N;
#else
    for (i = 0; i < SKIPPY_BALANCE_NS; ++i) z[i] = x[i];
#endif
    /* the delayed torso angle less the current joints (latency_on = "torso") */
    q4 = z[0] + z[1] + z[3] - m->q5 - m->q67;
    q4d = z[4] + z[5] + z[7] - m->q5d - m->q67d;
    /* the law at the time-aligned sensors: the observer's c_x and L, the prediction's momentum */
    law(z[0], z[1], z[2], z[4], z[8], z[5], u, cx_offset, &ob);
#if SKIPPY_CTRL_BAL_PREDICT
    {
        const float tau = SKIPPY_CTRL_BAL_TAU;
        const float Lt = ob.L + tau * (ob.Ld + ob.m * g * s->cxo) + 0.5f * tau * tau * ob.Ldd;
        const float q4d_new = (Lt - ob.c10 * m->q10d_hip - ob.c5 * m->q5d) / ob.c4;
        const float thd_d = z[4] + z[5] + z[7], thd_t = q4d_new + m->q5d + m->q67d;
        const float q4_new = z[0] + z[1] + z[3] + 0.5f * tau * (thd_d + thd_t) - m->q5 - m->q67;
        const int ok = isfinite(q4d_new) && isfinite(q4_new);
        float w = ((float)s->n * H_ - SKIPPY_CTRL_BAL_PREDICT_AFTER) / SKIPPY_CTRL_BAL_PREDICT_RAMP;
        w = w < 0.0f ? 0.0f : (w > 1.0f ? 1.0f : w);
        q4d = q4d + w * ((ok ? q4d_new : q4d) - q4d);
        q4 = q4 + w * ((ok ? q4_new : q4) - q4);
    }
#endif
    law(q4, m->q5, m->q10_hip, q4d, m->q10d_hip, m->q5d, u, cx_offset - s->cxo, &o);
    /* the CoM observer (7.9): c_xo = LPF(c_x_hat + (dL/dt) / (m g)), zero-order hold */
    {
        const float Ldot = (ob.L - s->L_prev) / H_;
        const float xin = ob.cx + Ldot / (ob.m * g);
        const float y = SKIPPY_CTRL_BAL_OBS_A * s->lp_y + SKIPPY_CTRL_BAL_OBS_B * s->lp_x;
        act = active && !restart && s->n >= SKIPPY_CTRL_BAL_OBS_N;
        if (act) {
            s->lp_y = y;
            s->lp_x = xin;
        }
        s->L_prev = ob.L;
        cxo_new = act ? y : s->cxo;
    }
    qdd = isfinite(o.qdd) ? o.qdd : 0.0f;
    F_restart = isfinite(o.force) ? o.force : 0.0f;
    if (SKIPPY_CTRL_BAL_RESTART_FMAX > 0.0f) {
        const float fm = SKIPPY_CTRL_BAL_RESTART_FMAX;
        F_restart = F_restart > fm ? fm : (F_restart < -fm ? -fm : F_restart);
    }
    qd = (restart ? bumpless(F_restart, m->nutd) : s->qd_cmd) + qdd * H_;
    w_cmd = SKIPPY_CTRL_GEAR * qd + skippy_spring_ff_step(&s->ff, o.force, m->spring_length, restart, active);
    if (active) s->qd_cmd = qd;
    s->n = active ? s->n + 1 : 0;
    s->cxo = cxo_new;
    out->w_cmd = w_cmd;
    out->cxo = cxo_new;
    out->force = o.force;
    out->qdd = qdd;
    out->valid = o.valid;
}
