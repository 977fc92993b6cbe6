/* skippy_dp.h: the double pendulum's balance controller in C99 (single precision).
 *
 * A port of skippy_jax.dp.control.control_law for the model's own controller (rolling, point or
 * slope: SKIPPY_CTRL_DP_CONTACT_R, SKIPPY_CTRL_DP_CONTACT_ALPHA say which): the controller model's
 * H_G and C_G (eqs. 6.4-6.5) in closed form from the tree's geometry (SKIPPY_CTRL_DP_*: body 1's CoM
 * and joint 2 from the circle's centre, body 2's CoM, masses, inertias, the model's radius and
 * slope), the contact matrix H_R / H_alpha (6.18 / 6.33), Y1, Y2, D, Tc (6.21-6.23), the momentum
 * terms L, L', L'' (6.11, 6.8 / 6.30, 6.20), the pole-placement gains (4.17-4.18, lambda1 = -1/Tc(q),
 * lambda2 = lambda3 = SKIPPY_CTRL_LAMBDA23, lambda4 = SKIPPY_CTRL_LAMBDA4), the law 4.16 / 6.24 and
 * the solve of 6.27 for the crossbar torque and accelerations. The controller input u comes from
 * the acausal filter and skippy_leaning_input (skippy_filters.h).
 * Angles in rad (q1: lower body, positive as the model's hinge axis 0 -1 0), rates in rad/s.
 * No dynamic memory; libm: sqrtf, sinf, cosf.
 */
#ifndef SKIPPY_DP_H
#define SKIPPY_DP_H

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    float tau; /* N m: the actuated joint's torque (6.27) */
    float qdd; /* rad/s^2: the actuated joint's acceleration (integrate it for the servo) */
    float L;   /* kg m^2/s: angular momentum about the contact (6.11) */
    float Ld;  /* N m (6.8 / 6.30) */
    float Ldd; /* N m/s (6.20) */
    float D;   /* D of 6.23 (0: unable to balance) */
    float Tc;  /* s: toppling time constant at this configuration */
} skippy_dp_out_t;

/* One evaluation of the balance law at y = [q1, q2], yd = [q1', q2'], input u (rad) and the CoM
 * observer's offset cx_offset (m; 0 without the observer). */
void skippy_dp_control(const float y[2], const float yd[2], float u, float cx_offset, skippy_dp_out_t *out);

#ifdef __cplusplus
}
#endif

#endif /* SKIPPY_DP_H */
