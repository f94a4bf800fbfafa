/* The dynamics of hil/plant/scara.py and hil/plant/uniq.py as hil/plant/_step.c calls them: each model's
 * fused kernel (Model.kernels) and its mass matrix and bias (Model._mass_matrix, Model._bias), the Python
 * expressions written again in the same order (_step.c says why and how). */
#include "_step.h"

/* Scara.kernels' acc4, the lock flags applied by the caller */
void scara_kernel(const Stepper *s, const double *q, const double *w, const double *t, double *x,
                         int *err)
{
    const ScaraK *k = &s->k.scara;
    const double *fv = s->fv, *fc = s->fc, *iv = s->ivc, *ref = s->ref;
    double n0 = t[0] - fv[0] * w[0] - fc[0] * tanh(w[0] * iv[0]);
    double n1 = t[1] - fv[1] * w[1] - fc[1] * tanh(w[1] * iv[1]);
    double n2 = t[2] - fv[2] * w[2] - fc[2] * tanh(w[2] * iv[2]);
    double n3 = t[3] - fv[3] * w[3] - fc[3] * tanh(w[3] * iv[3]);
    double c2 = py_cos(q[1], err);
    double bs = k->b * py_sin(q[1], err);
    double m11 = k->a + k->b2 * c2 + ref[0];
    double m12 = k->c + k->b * c2;
    double r1 = n0 + bs * (2.0 * w[0] + w[1]) * w[1];
    double r2 = n1 - bs * w[0] * w[0];
    double m12d = m12 * k->d;
    double c12 = k->dd - m12 * k->m44;
    double c13 = m12d - k->m22d;
    double c22 = m11 * k->m44 - k->dd;
    double c23 = m12d - m11 * k->d;
    double c33 = m11 * k->m22 - m12 * m12;
    double c11 = k->c11;
    double inv_det = py_div(1.0, m11 * c11 + m12 * c12 + k->d * c13, err);
    x[0] = (c11 * r1 + c12 * r2 + c13 * n3) * inv_det;
    x[1] = (c12 * r1 + c22 * r2 + c23 * n3) * inv_det;
    x[2] = py_div(n2 + k->weight, k->m_quill, err);
    x[3] = (c13 * r1 + c23 * r2 + c33 * n3) * inv_det;
}

/* Uniq.m11_terms: M11 and its partials d2, d3 (by q2 and q3) from the arm's angles' sines and cosines; the
 * fused kernel and the mass matrix share it, as the Python kernel's inline copy and Uniq.m11_terms agree */
static inline void uniq_m11(const UniqK *k, double s2, double c2, double s23, double c23, double *m11, double *d2,
                            double *d3)
{
    double mp = k->mp;
    double r2 = k->Lc2 * c2;
    double r3 = k->L2 * c2 + k->Lc3 * c23;
    double rp = k->L2 * c2 + k->L3 * c23;
    double z3 = k->L2 * s2 + k->Lc3 * s23;
    double zp = k->L2 * s2 + k->L3 * s23;
    *m11 = k->I1 + k->m2 * r2 * r2 + k->I2a * s2 * s2 + k->I2t * c2 * c2 + k->m3 * r3 * r3
           + k->I3a * s23 * s23 + k->I3t * c23 * c23 + mp * rp * rp;
    double k2 = k->k2f * s2 * c2;  /* k2f = 2 (I2a - I2t): the same product, left to right */
    double k3 = k->k3f * s23 * c23;
    *d3 = k3 - 2.0 * (k->m3 * r3 * k->Lc3 + mp * rp * k->L3) * s23;
    *d2 = -2.0 * k->m2 * r2 * k->Lc2 * s2 + k2 - 2.0 * (k->m3 * r3 * z3 + mp * rp * zp) + k3;
}

/* Uniq.kernels' acc3, the lock flags applied by the caller */
void uniq_kernel(const Stepper *s, const double *q, const double *w, const double *t, double *x, int *err)
{
    const UniqK *k = &s->k.uniq;
    const double *fv = s->fv, *fc = s->fc, *iv = s->ivc, *ref = s->ref;
    double w1 = w[0], w2 = w[1], w3 = w[2];
    double n0 = t[0] - fv[0] * w1 - fc[0] * tanh(w1 * iv[0]);
    double n1 = t[1] - fv[1] * w2 - fc[1] * tanh(w2 * iv[1]);
    double n2 = t[2] - fv[2] * w3 - fc[2] * tanh(w3 * iv[2]);
    double q1 = q[1], q2 = q[2];
    double s2 = py_sin(q1, err), c2 = py_cos(q1, err);
    double s23 = py_sin(q1 + q2, err), c23 = py_cos(q1 + q2, err);
    double m11, d2, d3;
    uniq_m11(k, s2, c2, s23, c23, &m11, &d2, &d3);
    double s3 = py_sin(q2, err), c3 = py_cos(q2, err);
    double es3 = k->e * s3;
    double g3 = k->g3 * c23;
    double r1 = n0 - (d2 * w2 + d3 * w3) * w1;
    double rr2 = n1 + 0.5 * d2 * w1 * w1 + es3 * (2.0 * w2 + w3) * w3 - k->g2 * c2 - g3;
    double rr3 = n2 + 0.5 * d3 * w1 * w1 - es3 * w2 * w2 - g3;
    double m22 = k->m22_0 + 2.0 * k->e * c3 + ref[1];
    double m23 = k->m23_0 + k->e * c3;
    double m33 = k->m33;
    double inv_det = py_div(1.0, m22 * m33 - m23 * m23, err);
    x[0] = py_div(r1, m11 + ref[0], err);
    x[1] = (m33 * rr2 - m23 * rr3) * inv_det;
    x[2] = (m22 * rr3 - m23 * rr2) * inv_det;
}

/* Scara._mass_matrix and Scara._bias */
void scara_terms(const Stepper *s, const double *q, const double *v, double m[][MAX_AXES], double *b,
                        int *err)
{
    const ScaraK *k = &s->k.scara;
    double c2 = py_cos(q[1], err);
    double h11 = k->a + 2.0 * k->b * c2;
    double h12 = k->c + k->b * c2;
    double i4 = k->i4;
    double rows[4][4] = {{h11, h12, 0.0, -i4}, {h12, k->c, 0.0, -i4}, {0.0, 0.0, k->mt, 0.0}, {-i4, -i4, 0.0, i4}};
    memcpy(m, rows, sizeof rows);
    double bs = k->b * py_sin(q[1], err);
    double w1 = v[0], w2 = v[1];
    b[0] = -bs * (2.0 * w1 + w2) * w2;
    b[1] = bs * w1 * w1;
    b[2] = -k->weight;
    b[3] = 0.0;
}

/* Uniq._mass_matrix and Uniq._bias, each with its Uniq.m11_terms */
void uniq_terms(const Stepper *s, const double *q, const double *v, double m[][MAX_AXES], double *b,
                       int *err)
{
    const UniqK *k = &s->k.uniq;
    double s2 = py_sin(q[1], err), c2 = py_cos(q[1], err);
    double s23 = py_sin(q[1] + q[2], err), c23 = py_cos(q[1] + q[2], err);
    double m11, d2, d3;
    uniq_m11(k, s2, c2, s23, c23, &m11, &d2, &d3);
    double c3 = py_cos(q[2], err);
    double m23 = k->m23_0 + k->e * c3;
    double m22 = k->m22_0 + 2.0 * k->e * c3;
    double rows[3][3] = {{m11, 0.0, 0.0}, {0.0, m22, m23}, {0.0, m23, k->m23_0}};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            m[i][j] = rows[i][j];
    double es3 = k->e * py_sin(q[2], err);
    double w1 = v[0], w2 = v[1], w3 = v[2];
    b[0] = (d2 * w2 + d3 * w3) * w1;
    b[1] = -0.5 * d2 * w1 * w1 - es3 * (2.0 * w2 + w3) * w3 + k->g2 * c2 + k->g3 * c23;
    b[2] = -0.5 * d3 * w1 * w1 + es3 * w2 * w2 + k->g3 * c23;
}
