/* What hil/plant/_step.c (the compiled sub-step loop of hil/plant/integrator.py) and hil/plant/_dynamics.c
 * (the SCARA's and the UNIQ arm's dynamics it calls) share: one plant's constants and the Python float
 * semantics both restate (see _step.c). */
#ifndef HIL_PLANT_STEP_H
#define HIL_PLANT_STEP_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define MAX_AXES 4

enum { OK = 0, ERR_DOMAIN, ERR_ZERO, ERR_SINGULAR };
enum { SCARA, UNIQ };

/* hil/plant/scara.py: Scara.compiled_dynamics, then what Scara.kernels takes out of the stages */
typedef struct {
    double a, b, c, i4, mt, weight;
    double b2, m22, d, m44, dd, c11, m_quill, m22d;
} ScaraK;

/* hil/plant/uniq.py: Uniq.compiled_dynamics, then what Uniq.kernels takes out of the stages */
typedef struct {
    double I1, m2, I2a, I2t, m3, I3a, I3t, Lc2, L2, Lc3, L3, mp, e, g2, g3, m22_0, m23_0;
    double k2f, k3f, m33;
} UniqK;

typedef struct {
    PyObject_HEAD
    int model;
    int n;
    union {
        ScaraK scara;
        UniqK uniq;
    } k;
    double fv[MAX_AXES], fc[MAX_AXES], ivc[MAX_AXES]; /* Plant._fv, _fc, _inv_vc */
    double lower[MAX_AXES], upper[MAX_AXES], ref[MAX_AXES], inv_ratio[MAX_AXES];
    int active[MAX_AXES]; /* Plant.active, ascending */
    int n_active;
    unsigned blocks[MAX_AXES]; /* Model.blocks as bit masks */
    int n_blocks;
    int stops;
    long long stop_hits;
} Stepper;

/* the first error of a call is the one Python raises (it stops there) */
static inline void fail(int *err, int code)
{
    if (*err == OK)
        *err = code;
}

/* math.sin and math.cos: an infinite argument is Python's "math domain error" */
static inline double py_sin(double x, int *err)
{
    if (isinf(x))
        fail(err, ERR_DOMAIN);
    return sin(x);
}

static inline double py_cos(double x, int *err)
{
    if (isinf(x))
        fail(err, ERR_DOMAIN);
    return cos(x);
}

/* a / b of Python floats: ZeroDivisionError for b == 0 */
static inline double py_div(double a, double b, int *err)
{
    if (b == 0.0) {
        fail(err, ERR_ZERO);
        return 0.0;
    }
    return a / b;
}

/* hil/plant/_dynamics.c: each model's fused kernel (q'' of the unlocked system with the joint friction, for
 * the joint torques t; the caller zeroes the locked axes) and its mass matrix without the reflected
 * inertia and bias (Model._mass_matrix, Model._bias) */
void scara_kernel(const Stepper *s, const double *q, const double *w, const double *t, double *x, int *err);
void uniq_kernel(const Stepper *s, const double *q, const double *w, const double *t, double *x, int *err);
void scara_terms(const Stepper *s, const double *q, const double *v, double m[][MAX_AXES], double *b, int *err);
void uniq_terms(const Stepper *s, const double *q, const double *v, double m[][MAX_AXES], double *b, int *err);

#endif
