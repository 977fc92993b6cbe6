/* skippy_filters.h: the balance controller's filters in C99 (single precision).
 *
 * Ports of skippy_jax/signals/filters.py, each a state struct with _init and _step:
 *   - skippy_butter_*:  the 2nd-order Butterworth low-pass (butterworth2: 400 rad/s at the 5 kHz
 *                       servo rate, Sec. 4.4.3), direct form II transposed like scipy's lfilter;
 *   - skippy_velest_*:  the motor-velocity estimate (velocity_estimator): backward difference of
 *                       the encoder angle times the servo rate, then the Butterworth;
 *   - skippy_acausal_*: the acausal filter AF of leaning in anticipation (acausal_filter, eq.
 *                       4.19): the first-order low-pass 1/(1 + Tc* s) run backwards in time;
 *   - skippy_response_*: the theoretical response q_t = q_c / (1 + s/(-lambda4)) (eq. 4.21).
 * The first-order filters are the exact first-order-hold discretisation of filters.py:
 *   y[k+1] = a y[k] + b0 x[k+1] + b1 x[k],
 * with a, b0, b1 computed offline (no exp on the target) into skippy_design.h
 * (SKIPPY_CTRL_AF_*, SKIPPY_CTRL_TR_*, at the controller period SKIPPY_SIM_CONTROL_DT).
 * No dynamic memory, no libm.
 */
#ifndef SKIPPY_FILTERS_H
#define SKIPPY_FILTERS_H

#ifdef __cplusplus
extern "C" {
#endif

/* Butterworth biquad registers (unit of the input). */
typedef struct {
    float z1;
    float z2;
} skippy_butter_t;

/* At steady state for a constant input x0 (scipy.signal.lfilter_zi), as butterworth2's init. */
void skippy_butter_init(skippy_butter_t *f, float x0);
/* One sample at the servo rate: returns the filtered value. */
float skippy_butter_step(skippy_butter_t *f, float x);

/* Motor-velocity estimator: previous encoder angle (rad) and the Butterworth on rad/s. */
typedef struct {
    float x_prev;
    skippy_butter_t bw;
} skippy_velest_t;

/* At rest at the encoder angle x0 (rad). */
void skippy_velest_init(skippy_velest_t *f, float x0);
/* New encoder angle x (rad) at the servo rate; returns the velocity estimate (rad/s). */
float skippy_velest_step(skippy_velest_t *f, float x);
/* The same from the angle increment since the last sample (rad): with an integer encoder count,
 * pass (count - count_prev) * 2 pi / counts, which keeps float32 exact for any total angle. */
float skippy_velest_step_delta(skippy_velest_t *f, float dx);

/* A first-order filter's output and its previous (forward) or next (acausal) input sample. */
typedef struct {
    float y;
    float x_other;
} skippy_first_order_t;

typedef skippy_first_order_t skippy_acausal_t;
typedef skippy_first_order_t skippy_response_t;

/* Acausal filter: start at rest at the command's LAST sample x_last (the command held after its
 * end), then call _step with x[N-2], x[N-3], ..., x[0]; each call returns q_f at that sample. */
void skippy_acausal_init(skippy_acausal_t *f, float x_last);
float skippy_acausal_step(skippy_acausal_t *f, float x);

/* Theoretical response: start at rest at the first command sample x0 (q_t[0] = x0), then call
 * _step with x[1], x[2], ...; each call returns q_t at that sample. */
void skippy_response_init(skippy_response_t *f, float x0);
float skippy_response_step(skippy_response_t *f, float x);

/* The controller input of eq. 4.19, u = q_f + alpha1 dq_f + alpha2 ddq_f
 * (SKIPPY_CTRL_ALPHA1, SKIPPY_CTRL_ALPHA2; the filter is linear: filtering
 * q_c + alpha1 dq_c + alpha2 ddq_c once gives the same u, as filters.leaning_input does). */
float skippy_leaning_input(float qf, float dqf, float ddqf);

/* Linear interpolation in a table y[0..n-1] (n >= 2) of uniformly spaced samples, at x in samples
 * (clamped to [0, n-1]): the hop's voltage profile (skippy_hop.c) and the springs' stiffness
 * table (skippy_ff.c). */
float skippy_table_lerp(const float *y, int n, float x);

/* The balance law's model and pole-placement gains from the contact matrix H_X (6.18) entries
 * HX01, HX02, HX11, HX12 and gravity g: D = HX01 HX12 - HX11 HX02, Y1 = HX01 / D, Y2 = HX11 / (g D)
 * (6.22), Tc = sqrt(HX11 / (-HX01 g)), and k = (kdd, kd, kL, kq) of 4.16 for lambda1 = -1/Tc,
 * lambda2 = lambda3 = l23, lambda4 = l4 (4.17-4.18); D and Tc are returned too. The double
 * pendulums' law (skippy_dp.c) and Skippy's (skippy_law.c). */
void skippy_law_gains(float HX01, float HX02, float HX11, float HX12, float g, float l23, float l4, float k[4],
                      float *D, float *Tc);

#ifdef __cplusplus
}
#endif

#endif /* SKIPPY_FILTERS_H */
