/* test_golden.c: the exported C functions against the golden vectors of skippy_jax (`make test`).
 *
 * Each golden/<name>.csv holds inputs (float32 values written with the shortest digits that
 * round-trip, so the C reads exactly what the JAX functions were given) and the JAX outputs
 * (float64, 17 digits). Every output is compared as
 *     |c - ref| <= ATOL + RTOL |ref|
 * with the tolerances below, chosen from float32 arithmetic (eps = 2^-23 = 1.19e-7) and the
 * conditioning of each computation; each comes with its reason. The measured maxima are printed.
 * Exit status 0 when everything is within tolerance, 1 otherwise.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "skippy_design.h"
#include "skippy_filters.h"
#ifdef SKIPPY_KIND_DOUBLE_PENDULUM
#include "skippy_dp.h"
#endif
#ifdef SKIPPY_KIND_SKIPPY2D
#include "skippy_calib.h"
#include "skippy_ff.h"
#include "skippy_hop.h"
#include "skippy_kin.h"
#include "skippy_law.h"
#include "skippy_balance.h"
#endif

#define MAX_COLS 128
#define MAX_ROWS 16384
#define LINE_LEN 8192

/* ---- tolerances ------------------------------------------------------------------------------
 * First-order filters (acausal filter, theoretical response), unit of the signal (amplitude ~1):
 * y[k+1] = a y[k] + b0 x[k+1] + b1 x[k] with 1 - a = dt/T: each step's rounding (~eps |y|) is
 * remembered for ~T/dt steps, and the float32 rounding of a, b0, b1 moves the pole and the DC
 * gain by ~eps/(1 - a); both are bounded by ~eps T/dt of the signal. Tolerance 4 eps T/dt
 * (9e-5 for Tc* = 0.19 s at 1 kHz); rounding errors of random sign keep the measured error
 * well below it (printed below). */
#define FLT_EPS32 1.1920929e-7
#define AF_ATOL (4.0 * FLT_EPS32 * SKIPPY_CTRL_AF_T / SKIPPY_SIM_CONTROL_DT)
#define TR_ATOL (4.0 * FLT_EPS32 * SKIPPY_CTRL_TR_T / SKIPPY_SIM_CONTROL_DT)
/* Butterworth biquad (400 rad/s at 5 kHz, input amplitude ~170 rad/s): its poles sit at
 * |z| = 0.94, 1 + a1 + a2 = 6.1e-3, so rounding a1, a2 to float32 changes the DC gain by
 * ~2 eps/6.1e-3 = 4e-5 relative (7e-3 rad/s at 170 rad/s); the rounding inside the loop less. */
#define BUTTER_ATOL 5e-3
#define BUTTER_RTOL 4e-5
/* Velocity estimator (encoder angle ~2-4 rad): the backward difference of two float32 angles
 * loses ulp(4 rad) = 4.8e-7 rad, times the 5 kHz rate: 2.4e-3 rad/s per sample before the
 * filter (which averages it), plus the Butterworth's own as above. */
#define VELEST_ATOL 5e-3
#define VELEST_RTOL 4e-5
#ifdef SKIPPY_KIND_SKIPPY2D
/* hopper6gq: ~60 float32 operations through acosf/atan2f. Inside the nut's travel the angles are
 * accurate to a few ulp (~2e-6 rad at 2 rad). Towards the ends of the range where the loops close
 * (the golden rows go to 1 mm from them) the triangles approach degeneracy and d acos(x)/dx =
 * -1/sin A amplifies the rounding: G reaches 110 rad/m with relative errors ~1e-4 there; the
 * velocities are G times rates. The Baumgarte terms multiply qn - q by 1/Tstab^2 = 2500 and
 * qdn - qd by 2/Tstab = 100, so one ulp of qn (2.4e-7 at |q| ~ 2) is 6e-4 in g. */
#define KIN_Q_ATOL 1e-5
#define KIN_Q_RTOL 1e-5
#define KIN_QD_ATOL 1e-4
#define KIN_QD_RTOL 3e-4
#define KIN_G_ATOL 1e-4
#define KIN_G_RTOL 3e-4
#define KIN_GS_ATOL 1e-2
#define KIN_GS_RTOL 3e-4
/* Hop profile: linear interpolation of samples <= 24 V: a few ulp of 24 V (~2e-6 V each), plus
 * the weight w = x - i of x = t/t_push (K-1) in float32 (~1e-6), times a sample step <= 20 V. */
#define HOP_V_ATOL 5e-5
#define HOP_V_RTOL 0.0
/* Phase machine: the phases and flags are integers (exact); u and the nut-speed command are a
 * few float32 operations on m- and rad-sized numbers (exp(-s/T) as a product of per-period
 * factors: after n periods its relative error is ~n eps, and the term it scales has decayed by
 * exp(-n dt/T)); push_time = (k - k_balance) dt in float32: ~ulp(6 s) = 4.8e-7 s. */
#define HOP_U_ATOL 1e-6
#define HOP_NUT_ATOL 1e-6
#define HOP_T_ATOL 2e-6
/* IMU calibration: the tree's CoM is a mass-weighted sum over 10 bodies of positions ~0.6 m built
 * from float32 sines and cosines of angles ~1 rad (a few ulp each: ~1e-7 m), on top of
 * hopper6gq's dependents (KIN_Q_ATOL 1e-5 rad at lever arms <= 0.5 m: ~5e-6 m); q4* = atan2 of
 * the CoM over its ~0.6 m height: ~1e-5 rad; the reference is Newton on the whole law in float64
 * (3 steps, converged to ~1e-12). */
#define CALIB_COM_ATOL 1e-5
#define CALIB_DQ_ATOL 3e-5
/* Spring feed-forward: the low-passed force (|F| < 1000 N in the golden rows) remembers each step's
 * float32 rounding for ~T/h steps, as the first-order filters above: 4 eps T/h of 1000 N (0.038 N
 * at T = 80 ms). Its difference dF = alpha (F_law - F_prev) then carries alpha times that, plus
 * the subtraction's rounding (2 eps |F|); dw = G dF / (h k(L)) scales it by G / (h k) (3.1e4 at
 * k = 1e5 N/m). The stiffness table interpolates to SKIPPY_CTRL_SPRING_K_TABLE_ERR (measured at
 * export on 16 points per step; random lengths may fall a little beyond those: 1.5x), which is
 * also dw's relative tolerance. */
#define FF_F_ATOL (4.0 * FLT_EPS32 * SKIPPY_CTRL_SPRING_FF_T / SKIPPY_SIM_CONTROL_DT * 1000.0)
#define FF_K_RTOL (1.5 * SKIPPY_CTRL_SPRING_K_TABLE_ERR + 1e-6)
/* Skippy's balance law: H_G and C_G are sums over 10 bodies of products of float32 Jacobians times
 * hopper6gq's G, whose relative error reaches a few 1e-4 towards the ends of the loops' range
 * (KIN_G_RTOL); they enter H_G, C_G, D and the gains linearly, so the outputs get the same relative
 * tolerance (3e-4; D and Tc measured at ~7e-6, the rows lie 5 mm inside the range). Absolute
 * floors for outputs near 0: the nut force of 4.22 is a sum of terms up to H22 q10'' ~ 236 kg x
 * 227 m/s^2 = 5e4 N, whose float32 rounding is ~1e-5 of that (0.5 N); q10'' (m/s^2) a difference of
 * terms ~1e3 (1e-2); L and its derivatives ~1e-3 of the momentum unit; c_x as the tree's CoM
 * (CALIB_COM_ATOL). */
#define LAW_RTOL 3e-4
#define LAW_ATOL_F 0.5
#define LAW_ATOL_QDD 1e-2
#define LAW_ATOL_L 1e-3
#define LAW_ATOL_CX CALIB_COM_ATOL
/* The balance controller's period (1200 scripted periods with a flight and a restart): the law's
 * outputs as above; the motor-speed command G qd integrates qd += qdd h, whose float32 rounding
 * (~eps |qd|, |qd| <= 1 m/s) accumulates over the periods: at most n eps |qd| G = 1200 x 1.2e-7 x
 * 0.5 m/s x 1571 rad/m = 0.11 rad/s (random signs keep it near sqrt(n) of that); the CoM observer
 * averages the law's c_x error (7.5e-7 m in the law's rows) over its 1 s time constant. The
 * periods' integer counts (the observer's hold) are exact. */
#define BAL_RTOL LAW_RTOL
#define BAL_ATOL_W 0.1
#define BAL_ATOL_CXO 2e-6
#endif
#ifdef SKIPPY_KIND_DOUBLE_PENDULUM
/* DP balance law: H_G, C_G in closed form against MJX's (float64). D = H01 H12 - H11 H02 is a
 * difference of nearly equal products (|D| ~ 4e-3 against products ~ 0.3 for rolling_dp_hw), so
 * its float32 relative error is ~eps 0.3/4e-3 ~ 1e-5; the outputs divide by D (Y1, Y2, gains
 * ~1e3, the solve of 6.27): torque and accelerations to ~1e-5 relative (measured 2e-6 to 6e-6 on
 * the shipped models, rwp to wheel and a slope). Absolute floors for values near 0: the torque
 * (N m) and L terms (kg m^2/s, N m, N m/s) ~ 10 ops of eps at magnitudes ~1; qdd (rad/s^2) is a
 * difference of terms ~1e3 (the gains times the state). */
#define DP_RTOL 5e-5
#define DP_ATOL_TAU 1e-4
#define DP_ATOL_QDD 1e-2
#define DP_ATOL_L 5e-6
#endif

typedef struct {
    char name[64];
    double max_abs;  /* largest |c - ref| */
    double max_rel;  /* largest |c - ref| / (atol + rtol |ref|): <= 1 passes */
    long n, bad;
} check_t;

static void check_init(check_t *c, const char *name)
{
    strncpy(c->name, name, sizeof c->name - 1);
    c->name[sizeof c->name - 1] = '\0';
    c->max_abs = c->max_rel = 0.0;
    c->n = c->bad = 0;
}

static void check(check_t *c, double got, double ref, double atol, double rtol)
{
    const double err = fabs(got - ref);
    const double lim = atol + rtol * fabs(ref);
    const double r = lim > 0.0 ? err / lim : (err > 0.0 ? HUGE_VAL : 0.0);
    c->n++;
    if (err > c->max_abs) c->max_abs = err;
    if (r > c->max_rel || r != r) c->max_rel = r;
    if (!(err <= lim)) c->bad++;
}

static int report(const check_t *c)
{
    printf("%-22s %6ld values  max |err| %.3e  max err/tol %.3f  %s\n", c->name, c->n, c->max_abs,
           c->max_rel, c->bad ? "FAIL" : "ok");
    return c->bad ? 1 : 0;
}

/* ---- CSV ------------------------------------------------------------------------------------ */

typedef struct {
    FILE *f;
    int ncol;
    char line[LINE_LEN];
    char path[256];
} csv_t;

static int csv_open(csv_t *c, const char *name)
{
    char *tok;
    snprintf(c->path, sizeof c->path, "golden/%s.csv", name);
    c->f = fopen(c->path, "r");
    if (!c->f) {
        fprintf(stderr, "cannot open %s\n", c->path);
        return 1;
    }
    if (!fgets(c->line, LINE_LEN, c->f)) {
        fprintf(stderr, "%s: empty\n", c->path);
        return 1;
    }
    c->ncol = 0;
    for (tok = strtok(c->line, ",\n"); tok; tok = strtok(NULL, ",\n")) c->ncol++;
    return 0;
}

/* reads one row into v (as double); returns the number of values, 0 at the end */
static int csv_row(csv_t *c, double *v)
{
    int n = 0;
    char *p, *end;
    if (!fgets(c->line, LINE_LEN, c->f)) return 0;
    p = c->line;
    while (n < MAX_COLS) {
        v[n++] = strtod(p, &end);
        if (end == p) {
            fprintf(stderr, "%s: bad number near '%.20s'\n", c->path, p);
            exit(2);
        }
        p = end;
        if (*p != ',') break;
        p++;
    }
    if (n != c->ncol) {
        fprintf(stderr, "%s: row with %d values, header has %d\n", c->path, n, c->ncol);
        exit(2);
    }
    return n;
}

/* ---- filters -------------------------------------------------------------------------------- */

static int test_butter(void)
{
    csv_t c;
    check_t k;
    double v[MAX_COLS];
    skippy_butter_t f;
    int first = 1;
    if (csv_open(&c, "butter")) return 1;
    check_init(&k, "butter");
    while (csv_row(&c, v)) { /* x, y */
        if (first) {
            skippy_butter_init(&f, (float)v[0]);
            first = 0;
        }
        check(&k, skippy_butter_step(&f, (float)v[0]), v[1], BUTTER_ATOL, BUTTER_RTOL);
    }
    fclose(c.f);
    return report(&k);
}

static int test_velest(void)
{
    csv_t c;
    check_t k;
    double v[MAX_COLS];
    skippy_velest_t f;
    int first = 1;
    if (csv_open(&c, "velest")) return 1;
    check_init(&k, "velest");
    while (csv_row(&c, v)) { /* x (rad), v (rad/s); row 0 initialises (the estimator at rest) */
        if (first) {
            skippy_velest_init(&f, (float)v[0]);
            first = 0;
        }
        check(&k, skippy_velest_step(&f, (float)v[0]), v[1], VELEST_ATOL, VELEST_RTOL);
    }
    fclose(c.f);
    return report(&k);
}

static double xs[MAX_ROWS], ys[MAX_ROWS];

static int read_xy(const char *name, long *n)
{
    csv_t c;
    double v[MAX_COLS];
    *n = 0;
    if (csv_open(&c, name)) return 1;
    while (*n < MAX_ROWS && csv_row(&c, v)) {
        xs[*n] = v[0];
        ys[*n] = v[1];
        (*n)++;
    }
    fclose(c.f);
    return 0;
}

static int test_acausal(void)
{
    check_t k;
    long n, i;
    skippy_acausal_t f;
    if (read_xy("acausal", &n) || n < 2) return 1;
    check_init(&k, "acausal");
    skippy_acausal_init(&f, (float)xs[n - 1]);
    check(&k, f.y, ys[n - 1], AF_ATOL, 0.0);
    for (i = n - 2; i >= 0; --i) {
        check(&k, skippy_acausal_step(&f, (float)xs[i]), ys[i], AF_ATOL, 0.0);
    }
    return report(&k);
}

static int test_response(void)
{
    check_t k;
    long n, i;
    skippy_response_t f;
    if (read_xy("response", &n) || n < 2) return 1;
    check_init(&k, "response");
    skippy_response_init(&f, (float)xs[0]);
    check(&k, f.y, ys[0], TR_ATOL, 0.0);
    for (i = 1; i < n; ++i) {
        check(&k, skippy_response_step(&f, (float)xs[i]), ys[i], TR_ATOL, 0.0);
    }
    return report(&k);
}

#ifdef SKIPPY_KIND_SKIPPY2D
/* ---- kinematics ------------------------------------------------------------------------------ */

static int test_kin(void)
{
    csv_t c;
    check_t kq, kqd, kG, kg, kv;
    double v[MAX_COLS];
    float q[10], qd[10], qn[10], qdn[10], G[10][5], g[10];
    int i, j, rc;
    if (csv_open(&c, "hopper_gq")) return 1;
    check_init(&kv, "hopper_gq valid");
    check_init(&kq, "hopper_gq qn");
    check_init(&kqd, "hopper_gq qdn");
    check_init(&kG, "hopper_gq G");
    check_init(&kg, "hopper_gq g");
    /* q0..q9, qd0..qd9, valid, qn0..qn9, qdn0..qdn9, G0_0..G9_4, g0..g9 */
    while (csv_row(&c, v)) {
        const double *ref = v + 21;
        for (i = 0; i < 10; ++i) {
            q[i] = (float)v[i];
            qd[i] = (float)v[10 + i];
        }
        rc = skippy_hopper_gq(q, qd, qn, qdn, G, g);
        check(&kv, rc == 0 ? 1.0 : 0.0, v[20], 0.0, 0.0);
        for (i = 0; i < 10; ++i) check(&kq, qn[i], ref[i], KIN_Q_ATOL, KIN_Q_RTOL);
        for (i = 0; i < 10; ++i) check(&kqd, qdn[i], ref[10 + i], KIN_QD_ATOL, KIN_QD_RTOL);
        for (i = 0; i < 10; ++i)
            for (j = 0; j < 5; ++j) check(&kG, G[i][j], ref[20 + 5 * i + j], KIN_G_ATOL, KIN_G_RTOL);
        for (i = 0; i < 10; ++i) check(&kg, g[i], ref[70 + i], KIN_GS_ATOL, KIN_GS_RTOL);
    }
    fclose(c.f);
    return report(&kv) | report(&kq) | report(&kqd) | report(&kG) | report(&kg);
}

/* ---- IMU calibration ------------------------------------------------------------------------- */

static int test_imu_calibration(void)
{
    csv_t c;
    check_t kd, kc, kv;
    double v[MAX_COLS];
    float q[10] = {0}, qd[10] = {0}, qn[10], qdn[10], G[10][5], g[10], com[2], dq4;
    int rc;
    if (csv_open(&c, "imu_calibration")) return 1;
    check_init(&kv, "imu_calibration loops closed");
    check_init(&kd, "imu_calibration dq4");
    check_init(&kc, "imu_calibration tree CoM");
    /* q4_read, q5, q10, dq4, com_x, com_y */
    while (csv_row(&c, v)) {
        rc = skippy_imu_calibration((float)v[0], (float)v[1], (float)v[2], &dq4);
        check(&kv, rc == 0 ? 1.0 : 0.0, 1.0, 0.0, 0.0);
        check(&kd, dq4, v[3], CALIB_DQ_ATOL, 0.0);
        q[4] = (float)v[1];
        q[9] = (float)v[2];
        skippy_hopper_gq(q, qd, qn, qdn, G, g);
        skippy_tree_com(qn, com);
        check(&kc, com[0], v[4], CALIB_COM_ATOL, 0.0);
        check(&kc, com[1], v[5], CALIB_COM_ATOL, 0.0);
    }
    fclose(c.f);
    return report(&kv) | report(&kd) | report(&kc);
}

/* ---- spring feed-forward ---------------------------------------------------------------------- */

static int test_spring_ff(void)
{
    csv_t c;
    check_t kf, kw, kk;
    double v[MAX_COLS];
    skippy_spring_ff_state_t s;
    int first = 1;
    float dw, k;
    double dw_atol;
    if (csv_open(&c, "spring_ff")) return 1;
    check_init(&kf, "spring_ff low-passed force");
    check_init(&kw, "spring_ff dw");
    check_init(&kk, "spring_ff stiffness table");
    /* F_law, L, active, restart, L_k, F, dw, k */
    while (csv_row(&c, v)) {
        if (first) {
            skippy_spring_ff_init(&s, (float)v[0]);
            first = 0;
        }
        dw = skippy_spring_ff_step(&s, (float)v[0], (float)v[1], v[3] > 0.5, v[2] > 0.5);
        check(&kf, skippy_spring_ff_force(&s), v[5], FF_F_ATOL, 0.0);
        k = skippy_spring_stiffness((float)v[1]);
        dw_atol = SKIPPY_CTRL_GEAR * SKIPPY_CTRL_SPRING_FF_ALPHA * (FF_F_ATOL + 2.0 * FLT_EPS32 * 1000.0)
                  / (SKIPPY_SIM_CONTROL_DT * k);
        check(&kw, dw, SKIPPY_CTRL_SPRING_FF ? v[6] : 0.0, dw_atol, FF_K_RTOL);
        check(&kk, skippy_spring_stiffness((float)v[4]), v[7], 0.0, FF_K_RTOL);
    }
    fclose(c.f);
    return report(&kf) | report(&kw) | report(&kk);
}

/* ---- hop ------------------------------------------------------------------------------------- */

static int test_hop_voltage(void)
{
    csv_t c;
    check_t k;
    double v[MAX_COLS];
    if (csv_open(&c, "hop_voltage")) return 1;
    check_init(&k, "hop_voltage");
    while (csv_row(&c, v)) check(&k, skippy_hop_voltage((float)v[0]), v[1], HOP_V_ATOL, HOP_V_RTOL);
    fclose(c.f);
    return report(&k);
}

static int test_hop_phase(void)
{
    csv_t c;
    check_t kp, kf, ku, kn, kt;
    double v[MAX_COLS];
    skippy_hop_state_t s;
    skippy_hop_in_t in;
    skippy_hop_out_t out;
    int first = 1;
    if (csv_open(&c, "hop_phase")) return 1;
    check_init(&kp, "hop_phase phase");
    check_init(&kf, "hop_phase flags");
    check_init(&ku, "hop_phase u");
    check_init(&kn, "hop_phase nut_speed");
    check_init(&kt, "hop_phase push_time");
    /* toe_z, toe_z_max_prev, q5, q5d, q10_hip, u_cmd | phase, active, restart, servo_on, landing,
     * u, nut_speed, push_time | cx (input) | placing */
    while (csv_row(&c, v)) {
        in.toe_z = (float)v[0];
        in.toe_z_max_prev = (float)v[1];
        in.q5 = (float)v[2];
        in.q5d = (float)v[3];
        in.q10_hip = (float)v[4];
        in.u_cmd = (float)v[5];
        in.cx = (float)v[14];
        if (first) {
            skippy_hop_init(&s, in.q5);
            first = 0;
        }
        skippy_hop_step(&s, &in, &out);
        check(&kp, out.phase, v[6], 0.0, 0.0);
        check(&kf, out.controller_active, v[7], 0.0, 0.0);
        check(&kf, out.controller_restart, v[8], 0.0, 0.0);
        check(&kf, out.servo_on, v[9], 0.0, 0.0);
        check(&kf, out.landing, v[10], 0.0, 0.0);
        check(&ku, out.u, v[11], HOP_U_ATOL, 0.0);
        check(&kn, out.nut_speed, v[12], HOP_NUT_ATOL, 0.0);
        check(&kt, out.push_time, v[13], HOP_T_ATOL, 0.0);
        check(&kf, out.placing, v[15], 0.0, 0.0);
    }
    fclose(c.f);
    return report(&kp) | report(&kf) | report(&ku) | report(&kn) | report(&kt);
}
#endif

#ifdef SKIPPY_KIND_SKIPPY2D
static int test_control_law(void)
{
    csv_t c;
    check_t kf, kq, kl, kc, kd, kv;
    double v[MAX_COLS];
    skippy_law_out_t o;
    float y[2], yd[2];
    if (csv_open(&c, "control_law")) return 1;
    check_init(&kv, "control_law loops closed");
    check_init(&kf, "control_law nut force");
    check_init(&kq, "control_law q10 acceleration");
    check_init(&kl, "control_law L and its derivatives");
    check_init(&kc, "control_law c_x");
    check_init(&kd, "control_law D and Tc");
    /* q4, q10, q5, q4d, q10d, q5d, u, cx_bias | force, qdd, L, Ld, Ldd, Lddd, cx, D, Tc, valid */
    while (csv_row(&c, v)) {
        y[0] = (float)v[0];
        y[1] = (float)v[1];
        yd[0] = (float)v[3];
        yd[1] = (float)v[4];
        skippy_control_law(y, yd, (float)v[2], (float)v[5], (float)v[6], (float)v[7], &o);
        check(&kv, o.valid ? 1.0 : 0.0, v[17], 0.0, 0.0);
        check(&kf, o.force, v[8], LAW_ATOL_F, LAW_RTOL);
        check(&kq, o.qdd, v[9], LAW_ATOL_QDD, LAW_RTOL);
        check(&kl, o.L, v[10], LAW_ATOL_L, LAW_RTOL);
        check(&kl, o.Ld, v[11], LAW_ATOL_L, LAW_RTOL);
        check(&kl, o.Ldd, v[12], LAW_ATOL_L, LAW_RTOL);
        check(&kl, o.Lddd, v[13], LAW_ATOL_L, LAW_RTOL);
        check(&kc, o.cx, v[14], LAW_ATOL_CX, 0.0);
        check(&kd, o.D, v[15], 0.0, LAW_RTOL);
        check(&kd, o.Tc, v[16], 0.0, LAW_RTOL);
    }
    fclose(c.f);
    return report(&kv) | report(&kf) | report(&kq) | report(&kl) | report(&kc) | report(&kd);
}
#endif

#ifdef SKIPPY_KIND_SKIPPY2D
static int test_balance(void)
{
    csv_t c;
    check_t kw, ko, kf, kq, kv;
    double v[MAX_COLS];
    skippy_balance_t s;
    skippy_balance_out_t o;
    skippy_meas_t m;
    int first = 1;
    if (csv_open(&c, "balance")) return 1;
    check_init(&kv, "balance loops closed");
    check_init(&kw, "balance motor speed command");
    check_init(&ko, "balance CoM observer");
    check_init(&kf, "balance nut force");
    check_init(&kq, "balance q10 acceleration");
    /* q4, q5, q67, q4d, q5d, q67d, q10_hip, q10d_hip, nutd, spring_length, u, cx_offset, active, restart
     * | w_cmd, cxo, force, qdd, valid; the controller initialised (settled) at the first row */
    while (csv_row(&c, v)) {
        m.q4 = (float)v[0];
        m.q5 = (float)v[1];
        m.q67 = (float)v[2];
        m.q4d = (float)v[3];
        m.q5d = (float)v[4];
        m.q67d = (float)v[5];
        m.q10_hip = (float)v[6];
        m.q10d_hip = (float)v[7];
        m.nutd = (float)v[8];
        m.spring_length = (float)v[9];
        if (first) {
            skippy_balance_init(&s, &m, (float)v[10], 0.0f, 1, (float)v[11]);
            first = 0;
        }
        skippy_balance_step(&s, &m, (float)v[10], (float)v[11], v[12] > 0.5, v[13] > 0.5, &o);
        check(&kv, o.valid ? 1.0 : 0.0, v[18], 0.0, 0.0);
        check(&kw, o.w_cmd, v[14], BAL_ATOL_W, BAL_RTOL);
        check(&ko, o.cxo, v[15], BAL_ATOL_CXO, 0.0);
        check(&kf, o.force, v[16], LAW_ATOL_F, BAL_RTOL);
        check(&kq, o.qdd, v[17], LAW_ATOL_QDD, BAL_RTOL);
    }
    fclose(c.f);
    return report(&kv) | report(&kw) | report(&ko) | report(&kf) | report(&kq);
}
#endif

#ifdef SKIPPY_KIND_DOUBLE_PENDULUM
static int test_dp_control(void)
{
    csv_t c;
    check_t kt, kq, kl, kd;
    double v[MAX_COLS];
    skippy_dp_out_t o;
    float y[2], yd[2];
    if (csv_open(&c, "dp_control")) return 1;
    check_init(&kt, "dp_control tau");
    check_init(&kq, "dp_control qdd");
    check_init(&kl, "dp_control L, Ld, Ldd");
    check_init(&kd, "dp_control D, Tc");
    /* q1, q2, q1d, q2d, u, cx_offset | tau, qdd, L, Ld, Ldd, D, Tc */
    while (csv_row(&c, v)) {
        y[0] = (float)v[0];
        y[1] = (float)v[1];
        yd[0] = (float)v[2];
        yd[1] = (float)v[3];
        skippy_dp_control(y, yd, (float)v[4], (float)v[5], &o);
        check(&kt, o.tau, v[6], DP_ATOL_TAU, DP_RTOL);
        check(&kq, o.qdd, v[7], DP_ATOL_QDD, DP_RTOL);
        check(&kl, o.L, v[8], DP_ATOL_L, DP_RTOL);
        check(&kl, o.Ld, v[9], DP_ATOL_L, DP_RTOL);
        check(&kl, o.Ldd, v[10], DP_ATOL_L, DP_RTOL);
        check(&kd, o.D, v[11], 0.0, DP_RTOL);
        check(&kd, o.Tc, v[12], 0.0, DP_RTOL);
    }
    fclose(c.f);
    return report(&kt) | report(&kq) | report(&kl) | report(&kd);
}
#endif

int main(void)
{
    int bad = 0;
    printf("skippy export golden test: %s (%s), model sha256 %.12s..., skippy_jax %s\n", SKIPPY_MACHINE,
           SKIPPY_KIND, SKIPPY_MODEL_SHA256, SKIPPY_JAX_VERSION);
    bad |= test_butter();
    bad |= test_velest();
    bad |= test_acausal();
    bad |= test_response();
#ifdef SKIPPY_KIND_SKIPPY2D
    bad |= test_kin();
    bad |= test_hop_voltage();
    bad |= test_hop_phase();
    bad |= test_imu_calibration();
    bad |= test_spring_ff();
    bad |= test_control_law();
    bad |= test_balance();
#endif
#ifdef SKIPPY_KIND_DOUBLE_PENDULUM
    bad |= test_dp_control();
#endif
    printf(bad ? "FAILED\n" : "all golden vectors within tolerance\n");
    return bad ? 1 : 0;
}
