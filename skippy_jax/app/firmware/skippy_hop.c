/* skippy_hop.c: see skippy_hop.h. Every number is skippy_design.h's. */
#include "skippy_hop.h"
#include "skippy_design.h"
#include "skippy_filters.h"

#ifndef SKIPPY_HOP_REENGAGE_TIME
#define SKIPPY_HOP_REENGAGE_TIME 0
#endif

#if SKIPPY_SPRINGS_MAIN_ENABLED
#define PROFILE SKIPPY_HOP_PROFILE_MAIN_SPRINGS
#define PROFILE_LEN SKIPPY_HOP_PROFILE_MAIN_SPRINGS_LEN
#else
#define PROFILE SKIPPY_HOP_PROFILE
#define PROFILE_LEN SKIPPY_HOP_PROFILE_LEN
#endif

float skippy_hop_voltage(float t)
{
    if (!(t >= 0.0f && t < SKIPPY_HOP_T_PUSH)) {
        return 0.0f;
    }
    return skippy_table_lerp(PROFILE, PROFILE_LEN, t / SKIPPY_HOP_T_PUSH * (float)(PROFILE_LEN - 1));
}

void skippy_hop_init(skippy_hop_state_t *s, float q5_standing)
{
    s->k = 0;
    s->flying = 0;
    s->on = 0;
    s->landed = 0;
    s->started_prev = 0;
    s->k_td = 0;
    s->q_on = SKIPPY_HOP_Q10_REF;
    s->e_return = 0.0f;
    s->q5_s = q5_standing;
}

int skippy_hop_step(skippy_hop_state_t *s, const skippy_hop_in_t *in, skippy_hop_out_t *out)
{
    const long k = s->k;
    const int before = k < SKIPPY_CTRL_HOP_K_BALANCE;
    const int pushing = !before && k < SKIPPY_CTRL_HOP_K_PUSH_END;
    const int after = k >= SKIPPY_CTRL_HOP_K_PUSH_END;
    int on, start, land = 0, placing = 0;

    /* the end of the previous period: a lift-off once the push has begun */
    if (s->started_prev && in->toe_z_max_prev > SKIPPY_CTRL_HOP_LIFT_HEIGHT) {
        s->flying = 1;
    }
#if SKIPPY_HOP_REENGAGE_TIME
    on = s->on || (after && k >= SKIPPY_CTRL_HOP_K_PUSH_END + SKIPPY_CTRL_HOP_N_OFF);
#else
    {
        /* a touchdown ends a flight; the controller comes on N_LAND periods after the first */
        const int td = after && s->flying && in->toe_z < SKIPPY_CTRL_HOP_TOUCH_HEIGHT;
        if (td) {
            s->flying = 0;
            if (!s->landed) {
                s->k_td = k;
            }
            s->landed = 1;
        }
        on = s->on || (s->landed && k >= s->k_td + SKIPPY_CTRL_HOP_N_LAND);
    }
#endif
    start = on && !s->on;
    if (start) {
        s->q_on = in->q10_hip;
        s->e_return = in->q10_hip - SKIPPY_HOP_Q10_REF;
    }
    if (before) {
        s->q5_s = in->q5;
    }
#if !SKIPPY_HOP_REENGAGE_TIME
    land = after && s->landed && !s->flying && !on;
    /* foot placement in the first flight: the servo moves the hip so that the CoM's offset from
     * the toe goes to SKIPPY_CTRL_HOP_FLIGHT_CX (off when SKIPPY_CTRL_HOP_FLIGHT_GAIN is 0) */
    placing = after && s->flying && !s->landed && !on && SKIPPY_CTRL_HOP_FLIGHT_GAIN > 0.0f;
#endif
    out->controller_active = before || on;
    out->controller_restart = start;
    out->landing = land;
    out->placing = placing;
    out->servo_on = out->controller_active || land || placing;
    /* 4.19's input for q_c(s) = q_ref + (q_on - q_ref) exp(-s/t_return), lambda2 = lambda3 */
    out->u = on ? SKIPPY_HOP_Q10_REF + s->e_return * SKIPPY_CTRL_HOP_RETURN_GAIN : in->u_cmd;
    out->nut_speed = land ? -SKIPPY_CTRL_HOP_YIELD_GAIN * (in->q5 - s->q5_s)
                                - SKIPPY_CTRL_HOP_YIELD_DAMPING * in->q5d
                     : placing ? -SKIPPY_CTRL_HOP_FLIGHT_GAIN * (in->cx - SKIPPY_CTRL_HOP_FLIGHT_CX)
                          : 0.0f;
    out->push_time = (float)(k - SKIPPY_CTRL_HOP_K_BALANCE) * SKIPPY_SIM_CONTROL_DT;
    out->phase = before ? SKIPPY_PHASE_BALANCE
                 : pushing ? SKIPPY_PHASE_PUSH
                 : on ? SKIPPY_PHASE_REBALANCE
                 : land ? SKIPPY_PHASE_LANDING
                        : SKIPPY_PHASE_OFF;
    if (on) {
        s->e_return *= SKIPPY_CTRL_HOP_RETURN_DECAY; /* exp(-control_dt / t_return) per period */
    }
    s->on = on;
    s->started_prev = !before;
    s->k = k + 1;
    return out->phase;
}
