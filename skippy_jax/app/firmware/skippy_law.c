/* skippy_law.c: see skippy_law.h. The tree's kinematics compose as skippy_calib.c's
 * skippy_tree_com (a body's offset and rotation in its parent, then its one joint at its origin:
 * a hinge, or a slide along its axis), here with each body's angular rate w, its origin's
 * acceleration at zero joint accelerations a (the velocity products: a fixed offset r turning at
 * w adds -w^2 r; a slide s along the world direction d adds -w^2 d s + 2 w s' perp(d)), and the
 * Jacobians of each body's CoM and angle (a hinge j with sense s_j moves a point c by
 * s_j perp(c - o_j) per unit q_j, a slide by its world direction; perp(v) = (-v_z, v_x)). */
#include <math.h>

#include "skippy_design.h"
#include "skippy_filters.h"
#include "skippy_calib.h"
#include "skippy_kin.h"
#include "skippy_law.h"

#define NB SKIPPY_TREE_NBODY
#define NK 4 /* reduced columns: q1, q4, q10 (G's columns 0, 2, 4) and q5 (column 3) */

static const int GCOL[NK] = {0, 2, 4, 3};

void skippy_control_law(const float y[2], const float yd[2], float q5, float q5d, float u, float cx_bias,
                        skippy_law_out_t *out)
{
    const float grav = SKIPPY_SIM_GRAVITY;
    float q[10] = {0}, qd[10] = {0}, q1[10], qd1[10], qn[10], qdn[10], G[10][5], g[10], com[2];
    float ox[NB + 1], oz[NB + 1], th[NB + 1], w[NB + 1], ax[NB + 1], az[NB + 1];
    float Jox[NB + 1][10], Joz[NB + 1][10], Jth[NB + 1][10];
    float HG[NK][NK] = {{0}}, CG[NK] = {0}, m = 0.0f;
    float HX01, HX02, HX11, HX12, HX21, HX22, D, Tc, cx, h50, h51;
    float kg[4], b0, b1;
    int b, j, i, k, rc;

    /* the configuration (controller_q) made consistent, then G and g at it (control_law evaluates
     * hopper_gq at the consistent state again: its Baumgarte terms vanish there) */
    q[3] = y[0];
    q[4] = q5;
    q[9] = y[1];
    qd[3] = yd[0];
    qd[9] = yd[1];
    rc = skippy_hopper_gq_r(q, qd, SKIPPY_TREE_RTOE, q1, qd1, G, g);
    skippy_hopper_gq_r(q1, qd1, SKIPPY_TREE_RTOE, qn, qdn, G, g);

    ox[0] = oz[0] = th[0] = w[0] = ax[0] = az[0] = 0.0f;
    for (j = 0; j < 10; ++j) Jox[0][j] = Joz[0][j] = Jth[0][j] = 0.0f;
    for (b = 1; b <= NB; ++b) {
        const int i0 = b - 1; /* the body's row in the arrays and its joint's index */
        const int par = (int)SKIPPY_TREE_PARENT[i0];
        const float cp = cosf(th[par]), sp = sinf(th[par]);
        const float px = SKIPPY_TREE_POS[2 * i0], pz = SKIPPY_TREE_POS[2 * i0 + 1];
        const float rx = cp * px - sp * pz, rz = sp * px + cp * pz; /* the offset in the world */
        float t = th[par] + SKIPPY_TREE_ROT[i0], wb = w[par];
        float x = ox[par] + rx, z = oz[par] + rz;
        float aX = ax[par] - w[par] * w[par] * rx, aZ = az[par] - w[par] * w[par] * rz;
        for (j = 0; j < 10; ++j) {
            Jox[b][j] = Jox[par][j] - rz * Jth[par][j];
            Joz[b][j] = Joz[par][j] + rx * Jth[par][j];
            Jth[b][j] = Jth[par][j];
        }
        if (SKIPPY_TREE_HINGE[i0] != 0.0f) {
            t += SKIPPY_TREE_HINGE[i0] * qn[i0];
            wb += SKIPPY_TREE_HINGE[i0] * qdn[i0];
            Jth[b][i0] += SKIPPY_TREE_HINGE[i0];
        } else {
            const float ct = cosf(t), st = sinf(t);
            const float dx = ct * SKIPPY_TREE_AXIS[2 * i0] - st * SKIPPY_TREE_AXIS[2 * i0 + 1];
            const float dz = st * SKIPPY_TREE_AXIS[2 * i0] + ct * SKIPPY_TREE_AXIS[2 * i0 + 1];
            const float sx = dx * qn[i0], sz = dz * qn[i0];
            x += sx;
            z += sz;
            aX += -wb * wb * sx - 2.0f * wb * qdn[i0] * dz;
            aZ += -wb * wb * sz + 2.0f * wb * qdn[i0] * dx;
            for (j = 0; j < 10; ++j) {
                Jox[b][j] += -sz * Jth[b][j];
                Joz[b][j] += sx * Jth[b][j];
            }
            Jox[b][i0] += dx;
            Joz[b][i0] += dz;
        }
        ox[b] = x;
        oz[b] = z;
        th[b] = t;
        w[b] = wb;
        ax[b] = aX;
        az[b] = aZ;
        {
            const float ct = cosf(t), st = sinf(t);
            const float ix = SKIPPY_TREE_IPOS[2 * i0], iz = SKIPPY_TREE_IPOS[2 * i0 + 1];
            const float cx_ = ct * ix - st * iz, cz_ = st * ix + ct * iz; /* CoM from the origin */
            const float mb = SKIPPY_TREE_MASS[i0], Ib = SKIPPY_TREE_INERTIA[i0];
            float JGx[NK], JGz[NK], JGt[NK], acx = aX - wb * wb * cx_, acz = aZ - wb * wb * cz_, alpha = 0.0f;
            for (k = 0; k < NK; ++k) JGx[k] = JGz[k] = JGt[k] = 0.0f;
            for (j = 0; j < 10; ++j) {
                const float jx = Jox[b][j] - cz_ * Jth[b][j], jz = Joz[b][j] + cx_ * Jth[b][j];
                for (k = 0; k < NK; ++k) {
                    JGx[k] += jx * G[j][GCOL[k]];
                    JGz[k] += jz * G[j][GCOL[k]];
                    JGt[k] += Jth[b][j] * G[j][GCOL[k]];
                }
                acx += jx * g[j]; /* + J g: qdd = G ydd + g */
                acz += jz * g[j];
                alpha += Jth[b][j] * g[j];
            }
            for (i = 0; i < NK; ++i) {
                for (k = 0; k < NK; ++k) HG[i][k] += mb * (JGx[i] * JGx[k] + JGz[i] * JGz[k]) + Ib * JGt[i] * JGt[k];
                CG[i] += mb * (JGx[i] * acx + JGz[i] * (acz + grav)) + Ib * JGt[i] * alpha;
            }
            m += mb;
        }
    }
    skippy_tree_com(qn, com);
    /* the contact matrix H_R (6.18): m r on (0, 1) and (1, 0) */
    HX01 = HG[0][1] + m * SKIPPY_TREE_RTOE;
    HX02 = HG[0][2];
    HX11 = HG[1][1];
    HX12 = HG[1][2];
    HX21 = HG[2][1];
    HX22 = HG[2][2];
    h50 = HG[0][3];
    h51 = HG[1][3];
    cx = com[0] - (qn[0] + qn[2]) + cx_bias; /* q1 + q3: the rolling contact point (6.8) */
    out->L = HX11 * yd[0] + HX12 * yd[1] + h51 * q5d;                    /* 7.5 */
    out->Ld = -m * grav * cx;                                             /* 7.6 */
    out->Ldd = -grav * (HX01 * yd[0] + HX02 * yd[1]) - grav * h50 * q5d; /* 4.10 */
    skippy_law_gains(HX01, HX02, HX11, HX12, grav, SKIPPY_CONTROL_LAMBDA23, SKIPPY_CONTROL_LAMBDA4, kg, &D, &Tc); /* 6.22, 4.17-4.18 */
    out->Lddd = kg[0] * out->Ldd + kg[1] * out->Ld + kg[2] * out->L + kg[3] * (y[1] - u); /* 4.16 */
    /* 4.22: [0 HX01 HX02; 0 HX11 HX12; -1 HX21 HX22] [F; q4''; q10''] = [-Lddd/g - C0; -C1; -C2] */
    b0 = -out->Lddd / grav - CG[0];
    b1 = -CG[1];
    {
        const float q4dd = (b0 * HX12 - HX02 * b1) / D;
        out->qdd = (HX01 * b1 - HX11 * b0) / D;
        out->force = HX21 * q4dd + HX22 * out->qdd + CG[2];
    }
    out->cx = cx;
    out->m = m;
    out->c4 = HX11;
    out->c10 = HX12;
    out->c5 = h51;
    out->D = D;
    out->Tc = Tc;
    out->valid = rc == 0;
}
