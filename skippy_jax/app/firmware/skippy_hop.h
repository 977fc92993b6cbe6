/* skippy_hop.h: Skippy's hop (thesis Sec. 7.4) for the firmware, C99 single precision.
 *
 *   - skippy_hop_voltage(t): the push's feed-forward main-motor voltage (V) at t seconds into
 *     the push, exactly as skippy_jax.skippy.hop.profile_voltage interpolates the profile
 *     (SKIPPY_HOP_PROFILE, or SKIPPY_HOP_PROFILE_MAIN_SPRINGS when SKIPPY_SPRINGS_MAIN_ENABLED):
 *     the K samples spread uniformly over [0, SKIPPY_HOP_T_PUSH], joined by straight lines, 0 V
 *     outside the push. Call it at every servo tick.
 *   - skippy_hop_step: the hop's phase machine of skippy_jax.skippy.hop.skippy_loop (balance,
 *     push, off/flight with the foot placement, landing, re-balance), one call per balance-controller
 *     period, on the signals the robot measures. It says what runs this period: the balance controller
 *     (and whether to restart it bumplessly), the servo, the landing's or the flight's nut-speed command, the q10
 *     input u of the balance law, and the time into the push for the voltage profile.
 * Re-engagement on the detected touchdown followed by the landing phase (the default of
 * `skippy simulate skippy2d --command hop`); compile with -DSKIPPY_HOP_REENGAGE_TIME=1 for the
 * thesis's timed re-engagement (controller back on SKIPPY_HOP_T_OFF after the push, no landing).
 * Timing is counted in whole controller periods (integers: no float time comparisons).
 */
#ifndef SKIPPY_HOP_H
#define SKIPPY_HOP_H

#ifdef __cplusplus
extern "C" {
#endif

enum {
    SKIPPY_PHASE_BALANCE = 0,   /* before the push: the balance controller */
    SKIPPY_PHASE_PUSH = 1,      /* feed-forward voltage profile, controller off */
    SKIPPY_PHASE_OFF = 2,       /* 0 V until the touchdown (flight) */
    SKIPPY_PHASE_REBALANCE = 3, /* the controller on again, u returning to q10_ref */
    SKIPPY_PHASE_LANDING = 4    /* after the touchdown: the servo yields the hip */
};

/* Voltage (V) of the push profile at t (s) into the push; 0 outside [0, t_push). */
float skippy_hop_voltage(float t);

typedef struct {
    long k;           /* controller periods since the start (the next call's period) */
    int flying;       /* the toe went above the lift height and has not come back down */
    int on;           /* the controller has re-engaged */
    int landed;       /* a touchdown was detected */
    int started_prev; /* the previous period was at or after the push's start */
    long k_td;        /* period of the first touchdown */
    float q_on;       /* m: hip q10 at the re-engagement */
    float e_return;   /* m: the q10 command's remaining return, (q_on - q_ref) exp(-s/t_return) */
    float q5_s;       /* rad: the ankle angle while standing (its last value before the push) */
} skippy_hop_state_t;

typedef struct {
    float toe_z;          /* m: toe height now (the period's start): the robot has no contact sensor;
                             the simulator's test is this height test, the firmware estimates it from
                             the IMU's torso angle and the encoders through the kinematics */
    float toe_z_max_prev; /* m: the highest toe height over the previous period */
    float q5;             /* rad: ankle encoder */
    float q5d;            /* rad/s: ankle rate */
    float q10_hip;        /* m: q10 from the hip's encoder through the 4-bar */
    float u_cmd;          /* m: the q10 command while balancing (normally SKIPPY_HOP_Q10_REF) */
    float cx;             /* m: the balance law's CoM offset from the toe, from the previous period
                             (evaluate the law's kinematics in flight too): the foot placement's input */
} skippy_hop_in_t;

typedef struct {
    int phase;              /* SKIPPY_PHASE_* */
    int controller_active;  /* run the balance law and use its velocity command */
    int controller_restart; /* re-engaging now: restart the integrator bumplessly */
    int servo_on;           /* the velocity servo drives the motor (else the push voltage / 0 V) */
    int landing;            /* the landing phase: the servo tracks nut_speed */
    int placing;            /* the first flight's foot placement: the servo tracks nut_speed, its motor
                               speed command clipped so that the servo's voltage V stays within
                               0.9 of the battery and of the current limit at the measured motor
                               speed w: |V| <= 0.9 V_b, |V - ke w| <= 0.9 I_max R, the command
                               (V + Kp w) / (Kp + ke) (skippy.control.servo_speed_bound) */
    float u;                /* m: the balance law's q10 input (4.19) */
    float nut_speed;        /* m/s: the landing's or the foot placement's nut-speed command
                               (x SKIPPY_CTRL_GEAR: motor rad/s) */
    float push_time;        /* s: time into the push at the period's start (skippy_hop_voltage at
                               push_time + i SKIPPY_SIM_SERVO_DT for servo tick i) */
} skippy_hop_out_t;

/* Start of the run (period 0), standing at the q10 command q_ref. */
void skippy_hop_init(skippy_hop_state_t *s, float q5_standing);
/* One controller period; returns the phase. */
int skippy_hop_step(skippy_hop_state_t *s, const skippy_hop_in_t *in, skippy_hop_out_t *out);

#ifdef __cplusplus
}
#endif

#endif /* SKIPPY_HOP_H */
