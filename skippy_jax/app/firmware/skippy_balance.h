/* skippy_balance.h: Skippy's 1 kHz balance controller around the law, in C99 (single precision).
 *
 * A port of skippy_jax.skippy.control.balance_controller's init and update for the configuration the
 * hop runs (skippy.hop.HopConfig.from_params(model).balance, checked at export): the IMU's latency as
 * a delay line of SKIPPY_CTRL_BAL_DELAY_N periods on the sensor vector, applied to the torso's angle
 * (q4 = theta_torso(t - latency) - q5(t) - q67(t), Sec. 4.4.3), the law at the time-aligned (all
 * delayed) sensors for the CoM observer (7.9) and, with SKIPPY_CTRL_BAL_PREDICT, the foot's angle and
 * rate carried over the latency by the angular momentum (ramped in after SKIPPY_CTRL_BAL_PREDICT_AFTER
 * s of balancing over SKIPPY_CTRL_BAL_PREDICT_RAMP s), the law at the current sensors
 * (skippy_control_law, q10 and its rate from the hip's 4-bar), the observer held for
 * SKIPPY_CTRL_BAL_OBS_DELAY s after each (re)start and while inactive, the acceleration integrator
 * to the nut-velocity command and the motor-speed command G v (forward Euler), its bumpless restart
 * (v + F / k_s, the force bounded by SKIPPY_CTRL_BAL_RESTART_FMAX when nonzero: the main springs),
 * and the series-elastic feed-forward (skippy_ff.h). Call skippy_balance_init once, standing, then
 * skippy_balance_step every controller period; send w_cmd to the motor's velocity servo while active.
 * No dynamic memory; libm as skippy_law.
 */
#ifndef SKIPPY_BALANCE_H
#define SKIPPY_BALANCE_H

#include "skippy_design.h"
#include "skippy_ff.h"

#ifdef __cplusplus
extern "C" {
#endif

#define SKIPPY_BALANCE_NS 9 /* the sensor vector through the delay line */
#if SKIPPY_CTRL_BAL_DELAY_N > 0
#define SKIPPY_BALANCE_NBUF SKIPPY_CTRL_BAL_DELAY_N
#else
#define SKIPPY_BALANCE_NBUF 1
#endif

typedef struct {
    float q4;       /* rad: foot angle (IMU + q5 + q67) */
    float q5;       /* rad: ankle (AksIM-2) */
    float q67;      /* rad: hip q6 + q7 */
    float q4d, q5d, q67d; /* rad/s */
    float q10_hip;  /* m: the nut travel the hip's 4-bar sees */
    float q10d_hip; /* m/s */
    float nutd;     /* m/s: the nut's speed (motor encoder) */
    float spring_length; /* m: the main springs' length (unused with rigid links) */
} skippy_meas_t;

typedef struct {
    float buf[SKIPPY_BALANCE_NBUF][SKIPPY_BALANCE_NS];
    int idx;
    float lp_y, lp_x;  /* the observer's low-pass (zero-order hold): output, previous input (m) */
    float L_prev;      /* kg m^2/s */
    float cxo;         /* m: the observer's estimate */
    float qd_cmd;      /* m/s: the integrator's nut-velocity command */
    long n;            /* controller periods since the (re)start (0 while inactive): its age n h */
    skippy_spring_ff_state_t ff;
} skippy_balance_t;

typedef struct {
    float w_cmd; /* rad/s: the motor-speed command (integrator plus feed-forward) */
    float cxo;   /* m: the observer's estimate after this period */
    float force; /* N: the law's nut force */
    float qdd;   /* m/s^2: the law's q10'' (0 where not finite) */
    int valid;   /* the loops close at the measured q10 */
} skippy_balance_out_t;

/* At rest at the measurement m: the delay line filled with it, the observer at cxo0 or, with
 * settled, at its fixed point at rest there (the law's c_x plus cx_offset: the law starts at
 * c_x = 0), the integrator at the bumpless command for the law's force at input u0 (m). */
void skippy_balance_init(skippy_balance_t *s, const skippy_meas_t *m, float u0, float cxo0, int settled,
                         float cx_offset);

/* One controller period at input u (m), the CoM-estimate offset cx_offset (m), active (0: off,
 * flight; the delay line keeps running, the observer and the integrator are frozen) and restart (1
 * at the period the controller is switched back on). */
void skippy_balance_step(skippy_balance_t *s, const skippy_meas_t *m, float u, float cx_offset, int active,
                         int restart, skippy_balance_out_t *out);

#ifdef __cplusplus
}
#endif

#endif /* SKIPPY_BALANCE_H */
