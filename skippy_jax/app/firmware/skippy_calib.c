/* skippy_calib.c: see skippy_calib.h. A port of skippy_jax.physics.planar.frames / tree_com
 * (MuJoCo's composition: a body's offset and rotation in its parent, then its joint: a hinge
 * about the body's origin, a slide along its axis) and of skippy_jax.skippy.model.balanced_q. */
#include <math.h>

#include "skippy_design.h"
#include "skippy_calib.h"
#include "skippy_kin.h"

void skippy_tree_com(const float q[10], float com[2])
{
    float ox[SKIPPY_TREE_NBODY + 1], oz[SKIPPY_TREE_NBODY + 1], th[SKIPPY_TREE_NBODY + 1];
    float mx = 0.0f, mz = 0.0f, m = 0.0f;
    int b;
    ox[0] = oz[0] = th[0] = 0.0f; /* the world */
    for (b = 1; b <= SKIPPY_TREE_NBODY; ++b) {
        const int i = b - 1; /* the body's row in the arrays, and its joint (one per body) */
        const int par = (int)SKIPPY_TREE_PARENT[i];
        const float cp = cosf(th[par]), sp = sinf(th[par]);
        const float px = SKIPPY_TREE_POS[2 * i], pz = SKIPPY_TREE_POS[2 * i + 1];
        float t = th[par] + SKIPPY_TREE_ROT[i];
        float x = ox[par] + cp * px - sp * pz, z = oz[par] + sp * px + cp * pz;
        float ct, st;
        if (SKIPPY_TREE_HINGE[i] != 0.0f) {
            t += SKIPPY_TREE_HINGE[i] * q[i]; /* about the body's origin (the joints' anchors are 0) */
            ct = cosf(t);
            st = sinf(t);
        } else {
            const float ax = SKIPPY_TREE_AXIS[2 * i], az = SKIPPY_TREE_AXIS[2 * i + 1];
            ct = cosf(t);
            st = sinf(t);
            x += (ct * ax - st * az) * q[i];
            z += (st * ax + ct * az) * q[i];
        }
        ox[b] = x;
        oz[b] = z;
        th[b] = t;
        {
            const float ix = SKIPPY_TREE_IPOS[2 * i], iz = SKIPPY_TREE_IPOS[2 * i + 1];
            const float mb = SKIPPY_TREE_MASS[i];
            mx += mb * (x + ct * ix - st * iz);
            mz += mb * (z + st * ix + ct * iz);
            m += mb;
        }
    }
    com[0] = mx / m;
    com[1] = mz / m;
}

int skippy_imu_calibration(float q4_read, float q5, float q10, float *dq4)
{
    float q[10] = {0}, qd[10] = {0}, qn[10], qdn[10], G[10][5], g[10], com[2];
    int rc;
    q[4] = q5;
    q[9] = q10;
    rc = skippy_hopper_gq(q, qd, qn, qdn, G, g); /* the dependents at q4 = 0 */
    skippy_tree_com(qn, com);
    *dq4 = q4_read - atan2f(com[0], com[1] - SKIPPY_TREE_RTOE);
    return rc;
}
