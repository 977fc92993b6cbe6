/* skippy_law.h: Skippy's balance law in C99 (single precision).
 *
 * A port of skippy_jax.skippy.control.control_law (Sec. 7.4, eqs. 7.1-7.6, 4.16-4.18, 4.22) on the
 * controller's model exported as SKIPPY_TREE_* (skippy_calib.h's tree): the dependents, G and g
 * of App. B's loops (skippy_hopper_gq, q1 = q2 = 0: the controller's frame at the contact point,
 * q5' = 0 in the configuration, eq. 7.1), the reduced H_G and C_G of the tree on the independents
 * (q1, q4, q10) and the ankle's column (q5) (physics.planar.tree_reduced: each body's CoM and
 * angle Jacobians times G, H_G = sum_b m_b Jc' Jc + I_b Jth' Jth, C_G = sum_b m_b Jc' (a_b + g
 * e_z) + I_b Jth' alpha_b with a_b, alpha_b the accelerations at ydd = 0), the contact matrix
 * H_R (6.18), Y1, Y2, D, Tc (6.21-6.23), L, L', L'' (7.5, 7.6, 4.10) with the ankle's measured
 * rate, the pole-placement gains (4.17-4.18: lambda1 = -1/Tc(q), lambda2 = lambda3 =
 * SKIPPY_CONTROL_LAMBDA23, lambda4 = SKIPPY_CONTROL_LAMBDA4) and the solve of 4.22 for the nut
 * force and q10''. The observer's offset enters as cx_bias (the CoM estimate's offset minus
 * c_xo, eq. 7.8); integrate qdd to the nut-velocity command for the servo (the controller's
 * acceleration integrator; the series-elastic feed-forward is skippy_ff.h's).
 * Lengths in m, angles in rad, rates in m/s and rad/s. No dynamic memory; libm: sqrtf, sinf,
 * cosf, atan2f, acosf (through skippy_kin).
 */
#ifndef SKIPPY_LAW_H
#define SKIPPY_LAW_H

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    float force; /* N: the nut force of 4.22 (rigid-body model) */
    float qdd;   /* m/s^2: q10'' (integrate it to the nut-velocity command) */
    float L;     /* kg m^2/s: angular momentum about the contact point (7.5) */
    float Ld;    /* N m: -m g c_x (7.6) */
    float Ldd;   /* N m/s (4.10) */
    float Lddd;  /* N m/s^2: the law 4.16 */
    float cx;    /* m: c_x the law used (from the contact point, with cx_bias) */
    float D;     /* D of 6.23 (0: unable to balance) */
    float Tc;    /* s: toppling time constant at this configuration */
    float m;     /* kg: the controller's model's mass */
    float c4, c10, c5; /* L's coefficients of q4', q10', q5' (7.5): the latency compensation's */
    int valid;   /* 1 when the loops close at q10 (skippy_hopper_gq returned 0) */
} skippy_law_out_t;

/* One evaluation of the balance law at y = (q4, q10), yd = (q4', q10'), the ankle q5 and its
 * measured rate q5d (0: eq. 7.1's q5' = 0), the controller input u (m) and cx_bias (m). */
void skippy_control_law(const float y[2], const float yd[2], float q5, float q5d, float u, float cx_bias,
                        skippy_law_out_t *out);

#ifdef __cplusplus
}
#endif

#endif /* SKIPPY_LAW_H */
