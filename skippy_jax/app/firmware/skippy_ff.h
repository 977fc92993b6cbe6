/* skippy_ff.h: the series-elastic feed-forward of Skippy's balance controller with the main springs
 * (skippy_jax.skippy.control.spring_feedforward, BalanceConfig.spring_feedforward; not in the
 * thesis, whose controller assumes rigid links), in C99 single precision.
 *
 * With the main springs in series between the nut and the hip's push rods, the hip lags the nut by
 * the springs' deflection F / k. The balance law asks for a nut force F (N) every controller period;
 * the servo's motor-speed command w_cmd (rad/s, the acceleration integrator's) then gets
 *     dw = G (F_k - F_{k-1}) / (h k(L)),
 * the nut moved ahead of the hip by the springs' change of deflection, with F the law's force
 * low-passed (first order, SKIPPY_CTRL_SPRING_FF_T: the law's 1 kHz force chatters under the
 * encoders' noise), G = SKIPPY_CTRL_GEAR, h the controller period and k(L) the springs' stiffness at
 * their measured length L (m; on the robot the difference of the nut's travel, from the motor
 * encoder, and the hip's push-rod travel, from the 4-bar's AksIM-2). At a (re)start and for
 * SKIPPY_CTRL_SPRING_FF_N_HOLD periods after it F follows the law's force unfiltered and nothing is
 * fed forward (the landing's restart, the start's transient). Without the controller active (flight,
 * the push) the filter keeps following the law's force and dw is 0.
 *
 * Call skippy_spring_ff_init once with the law's first force, then skippy_spring_ff_step every
 * controller period, after the balance law, and add its result to the servo's speed command.
 * With SKIPPY_CTRL_SPRING_FF = 0 (rigid links, or the feed-forward off) the step returns 0.
 *
 * The stiffness is the table SKIPPY_CTRL_SPRING_K (SKIPPY_CTRL_SPRING_K_LEN samples of
 * skippy_jax.physics.springs.stiffness from SKIPPY_CTRL_SPRING_K_LO to _HI, linear in between,
 * the end values held beyond; its measured error SKIPPY_CTRL_SPRING_K_TABLE_ERR).
 *
 * Tested (`make test`, golden/spring_ff.csv) against skippy_jax's own function on scripted
 * signals (a force with a swing, a step and noise; the springs' length over 0.55-1.0 L_R; a flight
 * and a landing's restart).
 */
#ifndef SKIPPY_FF_H
#define SKIPPY_FF_H

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    float F_prev; /* N: the low-passed law force of the previous period */
    long k;       /* controller periods since the (re)start while active (0 while inactive) */
} skippy_spring_ff_state_t;

/* The main springs' stiffness (N/m) at length L (m), from the table. */
float skippy_spring_stiffness(float L);

/* The state at the controller's start: F_prev = the law's first force (N). */
void skippy_spring_ff_init(skippy_spring_ff_state_t *s, float F_law);

/* One controller period: the law's force F_law (N; a non-finite one keeps the previous), the
 * springs' length L (m), restart (1 at the controller's (re)start period), active (1 while the
 * balance controller runs). Returns dw (rad/s) to add to the servo's motor-speed command. */
float skippy_spring_ff_step(skippy_spring_ff_state_t *s, float F_law, float L, int restart, int active);

/* The low-passed force of the last step (N). */
float skippy_spring_ff_force(const skippy_spring_ff_state_t *s);

#ifdef __cplusplus
}
#endif

#endif /* SKIPPY_FF_H */
