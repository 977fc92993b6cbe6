/* skippy_kin.h: Skippy's explicit loop constraints, App. B's hopper6gq in C99 (single precision).
 *
 * A port of skippy_jax.skippy.kinematics.hopper_gq_checked (itself the JAX port of the thesis's
 * MATLAB hopper6gq and R3Pkin, App. B.2). Joints are numbered as in the thesis, 0-based:
 * thesis q1..q10 are q[0]..q[9]; the independent ones are thesis q1, q2, q4, q5, q10
 * (q[0], q[1], q[3], q[4], q[9]), the columns of G.
 *
 * All lengths in m, angles in rad, rates in m/s and rad/s. The geometry (SKIPPY_KINE_*) and the
 * toe radius (SKIPPY_KIN_RTOE, default SKIPPY_CONTACT_RADIUS) come from skippy_design.h.
 * No dynamic memory; libm: sqrtf, sinf, cosf, atan2f, acosf only.
 */
#ifndef SKIPPY_KIN_H
#define SKIPPY_KIN_H

#ifdef __cplusplus
extern "C" {
#endif

/* Number of tree joints and of independent variables. */
#define SKIPPY_KIN_NQ 10
#define SKIPPY_KIN_NY 5

/* 1 if both of Skippy's loops (rocker/screw triangle, hip 4-bar) close at nut travel q10 (m). */
int skippy_q10_valid(float q10);

/* hopper6gq: from q, qd (only the independent entries are used for the solution; the others
 * enter the Baumgarte terms), compute
 *   qn, qdn: positions and velocities satisfying the constraints exactly,
 *   G (10 x 5): qd = G * qd[{0, 1, 3, 4, 9}],
 *   g (10): velocity-product plus Baumgarte terms, qdd = G * ydd + g (Tstab = SKIPPY_CTRL_TSTAB).
 * Returns 0 when q10 = q[9] lies where the loops close, nonzero otherwise; then, as the JAX
 * hopper_gq_checked does, the outputs are those at the middle of the valid range (all finite)
 * with qn[9] = q[9]. The outputs may not alias the inputs. */
int skippy_hopper_gq(const float q[10], const float qd[10], float qn[10], float qdn[10],
                     float G[10][5], float g[10]);

/* The same with the toe radius rtoe (m) given: the balance law's model uses the controller's
 * radius, SKIPPY_TREE_RTOE (max(contact.radius, R_MIN)), skippy_law.c. */
int skippy_hopper_gq_r(const float q[10], const float qd[10], float rtoe, float qn[10], float qdn[10],
                       float G[10][5], float g[10]);

#ifdef __cplusplus
}
#endif

#endif /* SKIPPY_KIN_H */
