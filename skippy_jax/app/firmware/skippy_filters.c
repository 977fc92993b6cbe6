/* skippy_filters.c: see skippy_filters.h. The coefficients are skippy_design.h's. */
#include "skippy_filters.h"
#include "skippy_design.h"

#include <math.h>

void skippy_butter_init(skippy_butter_t *f, float x0)
{
    f->z1 = SKIPPY_CTRL_BW_ZI1 * x0;
    f->z2 = SKIPPY_CTRL_BW_ZI2 * x0;
}

float skippy_butter_step(skippy_butter_t *f, float x)
{
    const float y = SKIPPY_CTRL_BW_B0 * x + f->z1;
    f->z1 = SKIPPY_CTRL_BW_B1 * x - SKIPPY_CTRL_BW_A1 * y + f->z2;
    f->z2 = SKIPPY_CTRL_BW_B2 * x - SKIPPY_CTRL_BW_A2 * y;
    return y;
}

void skippy_velest_init(skippy_velest_t *f, float x0)
{
    f->x_prev = x0;
    skippy_butter_init(&f->bw, 0.0f);
}

float skippy_velest_step(skippy_velest_t *f, float x)
{
    const float raw = (x - f->x_prev) * SKIPPY_CTRL_SERVO_RATE;
    f->x_prev = x;
    return skippy_butter_step(&f->bw, raw);
}

float skippy_velest_step_delta(skippy_velest_t *f, float dx)
{
    f->x_prev += dx;
    return skippy_butter_step(&f->bw, dx * SKIPPY_CTRL_SERVO_RATE);
}

void skippy_acausal_init(skippy_acausal_t *f, float x_last)
{
    f->y = x_last;
    f->x_other = x_last;
}

float skippy_acausal_step(skippy_acausal_t *f, float x)
{
    /* in reverse time the "previous" sample is the later one: y[k] = a y[k+1] + b0 x[k] + b1 x[k+1] */
    f->y = SKIPPY_CTRL_AF_A * f->y + SKIPPY_CTRL_AF_B0 * x + SKIPPY_CTRL_AF_B1 * f->x_other;
    f->x_other = x;
    return f->y;
}

void skippy_response_init(skippy_response_t *f, float x0)
{
    f->y = x0;
    f->x_other = x0;
}

float skippy_response_step(skippy_response_t *f, float x)
{
    f->y = SKIPPY_CTRL_TR_A * f->y + SKIPPY_CTRL_TR_B0 * x + SKIPPY_CTRL_TR_B1 * f->x_other;
    f->x_other = x;
    return f->y;
}

float skippy_leaning_input(float qf, float dqf, float ddqf)
{
    return qf + SKIPPY_CTRL_ALPHA1 * dqf + SKIPPY_CTRL_ALPHA2 * ddqf;
}

float skippy_table_lerp(const float *y, int n, float x)
{
    float w;
    int i;
    x = x < 0.0f ? 0.0f : (x > (float)(n - 1) ? (float)(n - 1) : x);
    i = (int)x; /* x >= 0: truncation is floor */
    if (i > n - 2) {
        i = n - 2;
    }
    w = x - (float)i;
    return (1.0f - w) * y[i] + w * y[i + 1];
}

void skippy_law_gains(float HX01, float HX02, float HX11, float HX12, float g, float l23, float l4, float k[4],
                      float *D, float *Tc)
{
    const float d = HX01 * HX12 - HX11 * HX02;
    const float Y1 = HX01 / d;
    const float Y2 = HX11 / (g * d);
    const float hmg = -HX01 * g;
    const float tc = sqrtf(HX11 / (hmg > 1e-12f ? hmg : 1e-12f));
    const float l1 = -1.0f / tc;
    const float a0 = l1 * l23 * l23 * l4;
    const float a1 = -(l1 * l23 * l23 + l1 * l23 * l4 + l1 * l23 * l4 + l23 * l23 * l4);
    const float a2 = l1 * l23 + l1 * l23 + l1 * l4 + l23 * l23 + l23 * l4 + l23 * l4;
    const float a3 = -(l1 + l23 + l23 + l4);
    k[0] = -a3;
    k[1] = -a2 + a0 * Y2 / Y1;
    k[2] = -a1;
    k[3] = -a0 / Y1;
    *D = d;
    *Tc = tc;
}
