/* skippy_calib.h: Skippy's IMU calibration on the standing robot (skippy_jax.skippy.hop.
 * settled_imu_correction, HopConfig.imu_calibration; not in the thesis), in C99 single precision.
 *
 * Standing balanced, the robot's true CoM is over the toe. The controller's model (the tree of
 * SKIPPY_TREE_*: the bodies' masses, CoMs and frames of skippy_jax.skippy.model.skippy_tree_model
 * for this design) puts its CoM over the toe at one foot angle q4* for the measured ankle q5 and
 * nut travel q10: the whole robot turns rigidly about the toe circle's centre with q4, so
 * q4* = atan2(c0x, c0y) with c0 the model's CoM relative to that centre at q4 = 0
 * (skippy_jax.skippy.model.balanced_q). The IMU's offset is the reading's difference from it:
 *     dq4 = q4_read - q4*,
 * which the firmware subtracts from every IMU pitch reading afterwards (q4 = theta_IMU - dq4 - q5
 * - q67). Procedure: stand balanced with the controller on for several CoM-observer time
 * constants (SKIPPY_CTRL_OBS_T; the robot still), average q4_read (the IMU's torso angle minus q5
 * and q67), q5 and the hip's q10 over about a second, call skippy_imu_calibration once, keep dq4.
 * With the model's own errors (masses, CoMs) the calibration also absorbs the standing posture's
 * CoM error as an attitude (exact for a pure IMU offset at every posture).
 *
 * Tested (`make test`, golden/imu_calibration.csv) against skippy_jax's own route, which shares
 * no code with this one: Newton's method on the settled CoM observer's fixed point of the whole
 * balance law (its c_x through H_R, the rolling contact term and the observer, float64).
 */
#ifndef SKIPPY_CALIB_H
#define SKIPPY_CALIB_H

#ifdef __cplusplus
extern "C" {
#endif

/* The controller model's CoM (x, y) in m, in the thesis's 2D frame (MuJoCo's x-z: com[1] is the
 * height), at the tree configuration q (10 joints, thesis q1..q10 as q[0..9]). */
void skippy_tree_com(const float q[10], float com[2]);

/* The IMU correction dq4 (rad) for the standing readings q4_read (rad: the foot angle from the
 * IMU, q5 and q67), q5 (rad: ankle encoder), q10 (m: the hip's nut travel through the 4-bar).
 * Returns skippy_hopper_gq's status: 0 when the loops close at q10 (else dq4 is that of the
 * middle of the valid range and must not be used). */
int skippy_imu_calibration(float q4_read, float q5, float q10, float *dq4);

#ifdef __cplusplus
}
#endif

#endif /* SKIPPY_CALIB_H */
