/* skippy_kin.c: App. B's hopper6gq and R3Pkin in single precision (see skippy_kin.h).
 *
 * Line by line the MATLAB of App. B.2, as skippy_jax/skippy/kinematics.py computes it (same
 * variable names), with its guards: the triangle's cosines are clipped just inside [-1, 1]
 * before acosf, and the squared side of R3Pkin case 1 is floored at eps^2, so that degenerate
 * triangles give finite numbers (they never occur inside the valid range).
 */
#include "skippy_kin.h"
#include "skippy_design.h"

#include <float.h>
#include <math.h>

#ifndef SKIPPY_KIN_RTOE
#define SKIPPY_KIN_RTOE SKIPPY_CONTACT_RADIUS /* m, toe radius rtoe (0: knife edge) */
#endif

#define HALF_PI 1.57079632679489662f

static float clip_cos(float x)
{
    const float lo = -1.0f + FLT_EPSILON, hi = 1.0f - FLT_EPSILON;
    return x < lo ? lo : (x > hi ? hi : x);
}

/* R3Pkin case 1 (A -> a, B, C): sides b, c about the input angle A with rate Ad. */
static void r3pkin_angle(float A, float b, float c, float Ad, float aBC[3], float G[3], float g[3])
{
    const float cosA = cosf(A), sinA = sinf(A);
    float a2 = b * b + c * c - 2.0f * b * c * cosA;
    float a, Ga, GB, Ad2;
    if (a2 < FLT_EPSILON * FLT_EPSILON) {
        a2 = FLT_EPSILON * FLT_EPSILON; /* a = 0 is where the MATLAB errors */
    }
    a = sqrtf(a2);
    aBC[0] = a;
    aBC[1] = atan2f(b * sinA, c - b * cosA);
    aBC[2] = atan2f(c * sinA, b - c * cosA);
    Ga = b * c * sinA / a;
    GB = (c * c - b * b - a2) / (2.0f * a2);
    G[0] = Ga;
    G[1] = GB;
    G[2] = -1.0f - GB;
    Ad2 = Ad * Ad;
    g[0] = Ad2 * (b * c * cosA - Ga * Ga) / a;
    g[1] = Ad2 * Ga * (b * b - c * c) / (a * a2);
    g[2] = -g[1];
}

/* R3Pkin case 2 (a -> A, B, C): constant sides b, c, variable side a with rate ad. */
static void r3pkin_side(float a, float b, float c, float ad, float ABC[3], float G[3], float g[3])
{
    const float cosA = clip_cos((b * b + c * c - a * a) / (2.0f * b * c));
    const float cosB = clip_cos((c * c + a * a - b * b) / (2.0f * c * a));
    const float cosC = clip_cos((a * a + b * b - c * c) / (2.0f * a * b));
    float sinA, sinB, GA, GB, ad2;
    ABC[0] = acosf(cosA);
    ABC[1] = acosf(cosB);
    ABC[2] = acosf(cosC);
    sinA = sinf(ABC[0]);
    GA = a / (b * c * sinA);
    GB = -cosC / (c * sinA);
    G[0] = GA;
    G[1] = GB;
    G[2] = -GA - GB;
    ad2 = ad * ad;
    sinB = sinA * (b / a);
    g[0] = ad2 * (1.0f / (b * c) - cosA * GA * GA) / sinA;
    g[1] = ad2 * ((b * b - c * c) / (c * a * a * a) - cosB * GB * GB) / sinB;
    g[2] = -g[0] - g[1];
}

static float q7_offset(void)
{
    return HALF_PI - SKIPPY_KINE_A6 + SKIPPY_KINE_A5 - SKIPPY_KINE_A3;
}

static int triangle_ok(float a, float b, float c)
{
    const float d = b > c ? b - c : c - b;
    return a > d && a < b + c;
}

int skippy_q10_valid(float q10)
{
    float ABC[3], G[3], g[3], eFmCE[3], B;
    const float a = SKIPPY_KINE_D56 - q10;
    const int ok1 = triangle_ok(a, SKIPPY_KINE_D05, SKIPPY_KINE_D06);
    r3pkin_side(a, SKIPPY_KINE_D05, SKIPPY_KINE_D06, 0.0f, ABC, G, g);
    B = HALF_PI - (-ABC[0] + q7_offset());
    r3pkin_angle(B, SKIPPY_KINE_D03, SKIPPY_KINE_D01, 0.0f, eFmCE, G, g);
    return ok1 && triangle_ok(eFmCE[0], SKIPPY_KINE_D14, SKIPPY_KINE_D34);
}

int skippy_hopper_gq(const float q[10], const float qd[10], float qn[10], float qdn[10],
                     float G[10][5], float g[10])
{
    return skippy_hopper_gq_r(q, qd, SKIPPY_KIN_RTOE, qn, qdn, G, g);
}

int skippy_hopper_gq_r(const float q[10], const float qd[10], float rtoe, float qn[10], float qdn[10],
                       float G[10][5], float g[10])
{
    const int valid = skippy_q10_valid(q[9]);
    /* an invalid q10 is replaced by the middle of the valid range (finite outputs) */
    const float q10 = valid ? q[9] : 0.5f * (SKIPPY_KINE_Q10_VALID_LO + SKIPPY_KINE_Q10_VALID_HI);
    const float qd10 = qd[9];
    float ABC[3], G1[3], g1[3], eFmCE[3], G2[3], g2[3], DEmAF[3], G3[3], g3[3];
    float q7, q9, G7, G9, g7, g9, B, Bd, e, ed, C, A, Cd, Ad, k6, k8;
    int i, j;

    for (i = 0; i < 10; ++i) {
        qn[i] = q[i];
        qdn[i] = qd[i];
        g[i] = 0.0f;
        for (j = 0; j < 5; ++j) {
            G[i][j] = 0.0f;
        }
    }
    /* Independent variables */
    G[0][0] = 1.0f;
    G[1][1] = 1.0f;
    G[3][2] = 1.0f;
    G[4][3] = 1.0f;
    G[9][4] = 1.0f;

    /* Rolling contact at ground */
    qn[2] = q[3] * -rtoe;
    qdn[2] = qd[3] * -rtoe;
    G[2][2] = -rtoe;

    /* First triangle (rocker, lever, torso) */
    r3pkin_side(SKIPPY_KINE_D56 - q10, SKIPPY_KINE_D05, SKIPPY_KINE_D06, -qd10, ABC, G1, g1);
    q7 = -ABC[0] + HALF_PI - SKIPPY_KINE_A6 + SKIPPY_KINE_A5 - SKIPPY_KINE_A3;
    q9 = -ABC[1] + SKIPPY_KINE_A6;
    G7 = G1[0];
    G9 = G1[1];
    g7 = -g1[0];
    g9 = -g1[1];

    /* Second and third triangles (hip 4-bar linkage) */
    B = HALF_PI - q7;
    Bd = -(G7 * qd10);
    r3pkin_angle(B, SKIPPY_KINE_D03, SKIPPY_KINE_D01, Bd, eFmCE, G2, g2); /* [e; F-C; E] */
    e = eFmCE[0];
    ed = G2[0] * Bd;
    r3pkin_side(e, SKIPPY_KINE_D14, SKIPPY_KINE_D34, ed, DEmAF, G3, g3); /* [D; E-A; F] */
    C = DEmAF[2] - eFmCE[1];
    A = eFmCE[2] - DEmAF[1];
    Cd = G3[2] * ed - G2[1] * Bd;
    Ad = G2[2] * Bd - G3[1] * ed;
    k6 = G3[2] * G2[0] - G2[1];
    k8 = G3[1] * G2[0] - G2[2];

    qn[5] = C - HALF_PI + SKIPPY_KINE_A3 + SKIPPY_KINE_A4;
    qn[6] = q7;
    qn[7] = HALF_PI - A;
    qn[8] = q9;
    qdn[5] = Cd;
    qdn[6] = G7 * qd10;
    qdn[7] = -Ad;
    qdn[8] = G9 * qd10;
    G[5][4] = k6 * -G7;
    G[6][4] = G7;
    G[7][4] = k8 * -G7;
    G[8][4] = G9;
    g[5] = k6 * -g7 + G3[2] * g2[0] + g3[2] - g2[1];
    g[6] = g7;
    g[7] = k8 * -g7 + G3[1] * g2[0] + g3[1] - g2[2];
    g[8] = g9;

    /* Stabilisation terms: gs = g + (qdn - qdo) 2/Tstab + (qn - qo)/Tstab^2 */
    for (i = 0; i < 10; ++i) {
        g[i] = g[i] + (qdn[i] - qd[i]) * 2.0f / SKIPPY_CTRL_TSTAB
               + (qn[i] - q[i]) / (SKIPPY_CTRL_TSTAB * SKIPPY_CTRL_TSTAB);
    }
    return valid ? 0 : 1;
}
