/* skippy_ff.c: see skippy_ff.h. Every number is skippy_design.h's. */
#include <math.h>

#include "skippy_ff.h"
#include "skippy_design.h"
#include "skippy_filters.h"

float skippy_spring_stiffness(float L)
{
    const float step = (SKIPPY_CTRL_SPRING_K_HI - SKIPPY_CTRL_SPRING_K_LO) / (float)(SKIPPY_CTRL_SPRING_K_LEN - 1);
    if (!(L > SKIPPY_CTRL_SPRING_K_LO)) {
        return SKIPPY_CTRL_SPRING_K[0];
    }
    if (!(L < SKIPPY_CTRL_SPRING_K_HI)) {
        return SKIPPY_CTRL_SPRING_K[SKIPPY_CTRL_SPRING_K_LEN - 1];
    }
    return skippy_table_lerp(SKIPPY_CTRL_SPRING_K, SKIPPY_CTRL_SPRING_K_LEN, (L - SKIPPY_CTRL_SPRING_K_LO) / step);
}

void skippy_spring_ff_init(skippy_spring_ff_state_t *s, float F_law)
{
    s->F_prev = F_law;
    s->k = 0;
}

float skippy_spring_ff_step(skippy_spring_ff_state_t *s, float F_law, float L, int restart, int active)
{
    const float F_raw = isfinite(F_law) ? F_law : s->F_prev;
    const int hold = restart || s->k < SKIPPY_CTRL_SPRING_FF_N_HOLD;
    const float dF = hold ? F_raw - s->F_prev : SKIPPY_CTRL_SPRING_FF_ALPHA * (F_raw - s->F_prev);
    float dw = 0.0f;
#if SKIPPY_CTRL_SPRING_FF
    if (active && !hold) {
        dw = SKIPPY_CTRL_GEAR * dF / (SKIPPY_SIM_CONTROL_DT * skippy_spring_stiffness(L));
    }
#else
    (void)L;
#endif
    s->F_prev = hold ? F_raw : s->F_prev + dF;
    s->k = active ? s->k + 1 : 0;
    return dw;
}

float skippy_spring_ff_force(const skippy_spring_ff_state_t *s)
{
    return s->F_prev;
}
