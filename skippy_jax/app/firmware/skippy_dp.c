/* skippy_dp.c: see skippy_dp.h.
 *
 * The controller's tree (skippy_jax.dp.model.tree_xml): body 1's frame origin
 * o = (q0 - r sin(alpha) + q_r cos(alpha), r cos(alpha) + q_r sin(alpha)) with q_r = -r q1 (6.2),
 * body 1 rotated by q1, body 2 at (0, L1) of body 1 rotated by q1 + q2; both hinges about -y, so a
 * body point (x, z) rotated by q sits at (x cos q - z sin q, x sin q + z cos q). With
 * y = (q0, q1, q2) and J_b the Jacobian of body b's CoM,
 *   H_G = sum_b m_b J_b^T J_b + I1 e1 e1^T + I2 (e1 + e2)(e1 + e2)^T,
 *   C_G = sum_b m_b J_b^T (a_b + g e_z),
 * a_b the CoM's acceleration at zero ydd (centripetal terms; o is linear in q1), which is MuJoCo's
 * H and qfrc_bias reduced by G (the JAX controller model).
 */
#include "skippy_dp.h"
#include "skippy_design.h"
#include "skippy_filters.h"

#include <math.h>

#define G_ SKIPPY_SIM_GRAVITY

void skippy_dp_control(const float y[2], const float yd[2], float u, float cx_offset, skippy_dp_out_t *out)
{
    const float r = SKIPPY_CTRL_DP_R, al = SKIPPY_CTRL_DP_ALPHA;
    const float m1 = SKIPPY_CTRL_DP_M1, m2 = SKIPPY_CTRL_DP_M2, m = m1 + m2;
    const float ca = cosf(al), sa = sinf(al);
    const float s1 = sinf(y[0]), c1 = cosf(y[0]);
    const float s12 = sinf(y[0] + y[1]), c12 = cosf(y[0] + y[1]);
    /* rotated body vectors: body 1's CoM, joint 2, body 2's CoM */
    const float b1x = SKIPPY_CTRL_DP_C1X * c1 - SKIPPY_CTRL_DP_C1Y * s1;
    const float b1z = SKIPPY_CTRL_DP_C1X * s1 + SKIPPY_CTRL_DP_C1Y * c1;
    const float jx = -SKIPPY_CTRL_DP_L1 * s1, jz = SKIPPY_CTRL_DP_L1 * c1;
    const float b2x = SKIPPY_CTRL_DP_C2X * c12 - SKIPPY_CTRL_DP_C2Y * s12;
    const float b2z = SKIPPY_CTRL_DP_C2X * s12 + SKIPPY_CTRL_DP_C2Y * c12;
    const float w1 = yd[0], w12 = yd[0] + yd[1];
    /* CoM Jacobians, columns (q0, q1, q2): d(R(q) v)/dq = (-v_z, v_x) */
    const float J1x[3] = {1.0f, -r * ca - b1z, 0.0f};
    const float J1z[3] = {0.0f, -r * sa + b1x, 0.0f};
    const float J2x[3] = {1.0f, -r * ca - jz - b2z, -b2z};
    const float J2z[3] = {0.0f, -r * sa + jx + b2x, b2x};
    /* accelerations at zero ydd (centripetal) */
    const float a1x = -w1 * w1 * b1x, a1z = -w1 * w1 * b1z;
    const float a2x = -w1 * w1 * jx - w12 * w12 * b2x, a2z = -w1 * w1 * jz - w12 * w12 * b2z;
    const float e1[3] = {0.0f, 1.0f, 0.0f}, e12[3] = {0.0f, 1.0f, 1.0f};
    float H[3][3], CG[3], HX01, HX02, HX11, HX12, HX21, HX22, D, Tc, cx;
    float k[4], Lddd, b0, b1, b2, q1dd, q2dd;
    int i, j;
    for (i = 0; i < 3; ++i) {
        for (j = 0; j < 3; ++j) {
            H[i][j] = m1 * (J1x[i] * J1x[j] + J1z[i] * J1z[j]) + m2 * (J2x[i] * J2x[j] + J2z[i] * J2z[j])
                      + SKIPPY_CTRL_DP_I1 * e1[i] * e1[j] + SKIPPY_CTRL_DP_I2 * e12[i] * e12[j];
        }
        CG[i] = m1 * (J1x[i] * a1x + J1z[i] * (a1z + G_)) + m2 * (J2x[i] * a2x + J2z[i] * (a2z + G_));
    }
    /* contact matrix (6.18 / 6.33): m r cos(alpha) on (0,1) and (1,0) */
    HX01 = H[0][1] + m * SKIPPY_CTRL_DP_CONTACT_R * cosf(SKIPPY_CTRL_DP_CONTACT_ALPHA);
    HX02 = H[0][2];
    HX11 = H[1][1];
    HX12 = H[1][2];
    HX21 = H[2][1];
    HX22 = H[2][2];
    /* the world CoM's x (q0 = 0) */
    {
        const float ox = -r * sa - r * y[0] * ca; /* o_x with q0 = 0, q_r = -r q1 */
        cx = (m1 * (ox + b1x) + m2 * (ox + jx + b2x)) / m - cx_offset;
    }
    out->L = HX11 * yd[0] + HX12 * yd[1];
    out->Ld = -m * G_ * (cx + SKIPPY_CTRL_DP_CONTACT_R * y[0] * cosf(SKIPPY_CTRL_DP_CONTACT_ALPHA));
    out->Ldd = -G_ * (HX01 * yd[0] + HX02 * yd[1]);
    skippy_law_gains(HX01, HX02, HX11, HX12, G_, SKIPPY_CTRL_LAMBDA23, SKIPPY_CTRL_LAMBDA4, k, &D, &Tc); /* 6.22, 4.17-4.18 */
    Lddd = k[0] * out->Ldd + k[1] * out->Ld + k[2] * out->L + k[3] * (y[1] - u); /* 4.16 / 6.24 */
    /* 6.27: [0 HX01 HX02; 0 HX11 HX12; -1 HX21 HX22] [tau; q1dd; q2dd] = b */
    b0 = -Lddd / G_ - CG[0];
    b1 = -CG[1];
    b2 = -CG[2];
    q1dd = (b0 * HX12 - HX02 * b1) / D;
    q2dd = (HX01 * b1 - HX11 * b0) / D;
    out->tau = HX21 * q1dd + HX22 * q2dd - b2;
    out->qdd = q2dd;
    out->D = D;
    out->Tc = Tc;
}
