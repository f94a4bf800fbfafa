/* The compiled sub-step loop of hil/plant/integrator.py: Plant.advance's RK4 sub-steps, each with its
 * locked set, its end stops and their impacts, for the SCARA (hil/plant/scara.py) and the UNIQ arm
 * (hil/plant/uniq.py, their dynamics in hil/plant/_dynamics.c), in one call per sample.
 *
 * It is the Python written again operation for operation, in the same order, so it gives the same doubles
 * bit for bit (tests/plant/test_plant_compiled.py): the models' fused kernels where the locked axes are
 * whole decoupled blocks, their mass matrix and bias with the constrained solve otherwise (the Python
 * single-axis path gives the same bits as that solve with one unknown), model.solve's elimination for
 * the impacts. The same libm sin, cos and tanh as Python's math module, with its errors (ValueError
 * "math domain error" for the sine or cosine of an infinity, ZeroDivisionError for a float divided by
 * zero, model.solve's "singular matrix"); no contraction of a * b + c into a fused multiply-add and no
 * sin and cos of one angle fused into sincos (setup.py's flags). Every constant comes in as an argument
 * from the Python side, which declares it (Model.compiled_dynamics, the Plant's friction and stops).
 * HIL_PURE_PYTHON=1 selects the Python loop.
 */
#include "_step.h"
#include <structmember.h>

/* Plant._whole_blocks: the locked set is a union of the model's decoupled blocks */
static int whole(const Stepper *s, unsigned locked)
{
    for (int k = 0; k < s->n_blocks; k++) {
        unsigned blk = s->blocks[k];
        if ((blk & locked) && (blk & ~locked))
            return 0;
    }
    return 1;
}

/* the model's Model._mass_matrix (without the reflected inertia) and Model._bias */
static void terms(const Stepper *s, const double *q, const double *v, double m[][MAX_AXES], double *b, int *err)
{
    if (s->model == SCARA)
        scara_terms(s, q, v, m, b, err);
    else
        uniq_terms(s, q, v, m, b, err);
}

/* hil.plant.model.solve on an n x (n + 1) augmented matrix: partial pivoting, the first largest pivot */
static void solve(int n, double a[][MAX_AXES + 1], double *x, int *err)
{
    for (int col = 0; col < n; col++) {
        int pivot = col;
        double best = fabs(a[col][col]);
        for (int r = col + 1; r < n; r++) {
            if (fabs(a[r][col]) > best) {
                best = fabs(a[r][col]);
                pivot = r;
            }
        }
        if (a[pivot][col] == 0.0) {
            fail(err, ERR_SINGULAR);
            return;
        }
        for (int c = 0; c <= n; c++) {
            double t = a[col][c];
            a[col][c] = a[pivot][c];
            a[pivot][c] = t;
        }
        double *head = a[col];
        double inv = py_div(1.0, head[col], err);
        for (int r = col + 1; r < n; r++) {
            double *row = a[r];
            double factor = row[col] * inv;
            if (factor != 0.0)
                for (int c = col; c <= n; c++)
                    row[c] -= factor * head[c];
        }
    }
    for (int r = n - 1; r >= 0; r--) {
        double *row = a[r];
        double acc = row[n];
        for (int c = r + 1; c < n; c++)
            acc -= row[c] * x[c];
        x[r] = py_div(acc, row[r], err);
    }
}

/* Plant._constrained (with _accel's friction): q''_i = 0 on the locked axes, the free axes' rows of
 * M q'' = net - b solved */
static void constrained(const Stepper *s, const double *q, const double *v, const double *tau, unsigned locked,
                        double *acc, int *err)
{
    int n = s->n, free[MAX_AXES], nf = 0;
    double net[MAX_AXES], m[MAX_AXES][MAX_AXES], b[MAX_AXES];
    for (int i = 0; i < n; i++) {
        acc[i] = 0.0;
        if (!(locked & (1u << i))) {
            free[nf++] = i;
            net[i] = tau[i] - s->fv[i] * v[i] - s->fc[i] * tanh(v[i] * s->ivc[i]);
        }
    }
    if (!nf)
        return;
    terms(s, q, v, m, b, err);
    if (*err)
        return;
    const double *ref = s->ref;
    if (nf == 1) {
        int i = free[0];
        acc[i] = py_div(net[i] - b[i], m[i][i] + ref[i], err);
        return;
    }
    for (int k = 0; k < nf; k++)
        m[free[k]][free[k]] += ref[free[k]];
    if (nf == 2) {
        int i = free[0], j = free[1];
        double ri = net[i] - b[i], rj = net[j] - b[j];
        double mii = m[i][i], mij = m[i][j], mjj = m[j][j];
        double inv_det = py_div(1.0, mii * mjj - mij * mij, err);
        acc[i] = (mjj * ri - mij * rj) * inv_det;
        acc[j] = (mii * rj - mij * ri) * inv_det;
        return;
    }
    double a[MAX_AXES][MAX_AXES + 1], x[MAX_AXES];
    for (int r = 0; r < nf; r++) {
        for (int c = 0; c < nf; c++)
            a[r][c] = m[free[r]][free[c]];
        a[r][nf] = net[free[r]] - b[free[r]];
    }
    solve(nf, a, x, err);
    if (*err)
        return;
    for (int r = 0; r < nf; r++)
        acc[free[r]] = x[r];
}

/* Plant._accel: q'' with the axes of `locked` held */
static void accel(const Stepper *s, const double *q, const double *v, const double *tau, unsigned locked,
                  double *acc, int *err)
{
    if (!whole(s, locked)) {
        constrained(s, q, v, tau, locked, acc, err);
        return;
    }
    if (s->model == SCARA)
        scara_kernel(s, q, v, tau, acc, err);
    else
        uniq_kernel(s, q, v, tau, acc, err);
    for (int i = 0; i < s->n; i++)
        if (locked & (1u << i))
            acc[i] = 0.0;
}

/* Plant._rk4: one RK4 step of (q, v) whose first stage's acceleration a1 is known */
static void rk4(const Stepper *s, double *q, double *v, const double *a1, const double *tau, double h,
                unsigned locked, int *err)
{
    int n = s->n;
    double hh = 0.5 * h;
    double q2[MAX_AXES], v2[MAX_AXES], a2[MAX_AXES], q3[MAX_AXES], v3[MAX_AXES], a3[MAX_AXES];
    double q4[MAX_AXES], v4[MAX_AXES], a4[MAX_AXES];
    for (int i = 0; i < n; i++) {
        q2[i] = q[i] + hh * v[i];
        v2[i] = v[i] + hh * a1[i];
    }
    accel(s, q2, v2, tau, locked, a2, err);
    if (*err)
        return;
    for (int i = 0; i < n; i++) {
        q3[i] = q[i] + hh * v2[i];
        v3[i] = v[i] + hh * a2[i];
    }
    accel(s, q3, v3, tau, locked, a3, err);
    if (*err)
        return;
    for (int i = 0; i < n; i++) {
        q4[i] = q[i] + h * v3[i];
        v4[i] = v[i] + h * a3[i];
    }
    accel(s, q4, v4, tau, locked, a4, err);
    if (*err)
        return;
    double h6 = h / 6.0;
    for (int i = 0; i < n; i++) {
        q[i] = q[i] + h6 * (v[i] + 2.0 * (v2[i] + v3[i]) + v4[i]);
        v[i] = v[i] + h6 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i]);
    }
}

/* Plant._locked_set: the axes held for the next sub-step (the braked ones and those a stop presses),
 * and the first stage's acceleration with them in acc */
static unsigned locked_set(const Stepper *s, const double *q, double *v, const double *tau, unsigned braked,
                           double *acc, int *err)
{
    accel(s, q, v, tau, braked, acc, err);
    if (*err || !s->stops)
        return braked;
    unsigned pressed = 0;
    for (int k = 0; k < s->n_active; k++) {
        int i = s->active[k];
        if ((q[i] >= s->upper[i] && v[i] >= 0.0 && acc[i] > 0.0) || (q[i] <= s->lower[i] && v[i] <= 0.0 && acc[i] < 0.0))
            pressed |= 1u << i;
    }
    if (!pressed)
        return braked;
    unsigned locked = braked | pressed;
    int still = 1;
    for (int i = 0; i < s->n; i++) {
        if (pressed & (1u << i)) {
            if (v[i] != 0.0)
                still = 0;
            v[i] = 0.0;
        }
    }
    if (still && whole(s, locked)) {
        for (int i = 0; i < s->n; i++)
            if (pressed & (1u << i))
                acc[i] = 0.0; /* a decoupled block: locking it changes nothing else */
        return locked;
    }
    accel(s, q, v, tau, locked, acc, err);
    return locked;
}

/* Plant._impact: v_S -> 0 on the hit axes, v_F += M_FF^-1 M_FS v_S on the free ones */
static void impact(const Stepper *s, const double *q, double *v, unsigned hit, unsigned locked, int *err)
{
    int n = s->n, free[MAX_AXES], nf = 0;
    unsigned stopped = hit | locked;
    for (int i = 0; i < n; i++)
        if (!(stopped & (1u << i)))
            free[nf++] = i;
    if (nf) {
        double m[MAX_AXES][MAX_AXES], b[MAX_AXES], a[MAX_AXES][MAX_AXES + 1], dv[MAX_AXES];
        terms(s, q, v, m, b, err); /* Model.mass_matrix: the reflected inertia on every diagonal entry */
        if (*err)
            return;
        for (int i = 0; i < n; i++)
            m[i][i] += s->ref[i];
        for (int r = 0; r < nf; r++) {
            double sum = 0.0; /* Python's sum() of floats: 0 + the first, then in the set's (ascending) order */
            for (int c = 0; c < nf; c++)
                a[r][c] = m[free[r]][free[c]];
            for (int j = 0; j < n; j++)
                if (hit & (1u << j))
                    sum += m[free[r]][j] * v[j];
            a[r][nf] = sum;
        }
        solve(nf, a, dv, err);
        if (*err)
            return;
        for (int r = 0; r < nf; r++)
            v[free[r]] += dv[r];
    }
    for (int i = 0; i < n; i++)
        if (hit & (1u << i))
            v[i] = 0.0;
}

/* Plant._enforce_stops: an axis past a stop is put back on it; those that hit it take an impact */
static void enforce_stops(Stepper *s, double *q, double *v, unsigned locked, int *err)
{
    unsigned hit = 0;
    int hits = 0;
    for (int k = 0; k < s->n_active; k++) {
        int i = s->active[k];
        if (q[i] > s->upper[i]) {
            q[i] = s->upper[i];
            if (v[i] > 0.0) {
                hit |= 1u << i;
                hits++;
            }
        } else if (q[i] < s->lower[i]) {
            q[i] = s->lower[i];
            if (v[i] < 0.0) {
                hit |= 1u << i;
                hits++;
            }
        }
    }
    if (hit) {
        s->stop_hits += hits;
        impact(s, q, v, hit, locked, err);
    }
}

static int read_doubles(PyObject *list, double *out, int n, const char *what)
{
    if (!PyList_Check(list) || PyList_GET_SIZE(list) != n) {
        PyErr_Format(PyExc_TypeError, "%s: a list of %d floats expected", what, n);
        return -1;
    }
    for (int i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(PyList_GET_ITEM(list, i));
        if (out[i] == -1.0 && PyErr_Occurred())
            return -1;
    }
    return 0;
}

static int write_doubles(PyObject *list, const double *x, int n)
{
    for (int i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(x[i]);
        if (f == NULL)
            return -1;
        PyList_SetItem(list, i, f); /* steals f, releases the old item */
    }
    return 0;
}

/* advance(q, v, tau_motor, braked, steps, h): Plant.advance's sub-step loop; q and v (lists) updated in place */
static PyObject *stepper_advance(Stepper *s, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "advance(q, v, tau_motor, braked, steps, h)");
        return NULL;
    }
    int n = s->n;
    double q[MAX_AXES], v[MAX_AXES], tau[MAX_AXES], a1[MAX_AXES];
    if (read_doubles(args[0], q, n, "q") < 0 || read_doubles(args[1], v, n, "v") < 0
        || read_doubles(args[2], tau, n, "tau_motor") < 0)
        return NULL;
    for (int i = 0; i < n; i++)
        tau[i] = tau[i] * s->inv_ratio[i]; /* Plant.joint_torques */
    unsigned braked = 0;
    PyObject *it = PyObject_GetIter(args[3]);
    if (it == NULL)
        return NULL;
    PyObject *item;
    while ((item = PyIter_Next(it)) != NULL) {
        long i = PyLong_AsLong(item);
        Py_DECREF(item);
        if (i < 0 || i >= n) {
            Py_DECREF(it);
            if (!PyErr_Occurred())
                PyErr_Format(PyExc_ValueError, "braked axis %ld is not one of 0..%d", i, n - 1);
            return NULL;
        }
        braked |= 1u << i;
    }
    Py_DECREF(it);
    long steps = PyLong_AsLong(args[4]);
    double h = PyFloat_AsDouble(args[5]);
    if (PyErr_Occurred())
        return NULL;
    int err = OK;
    for (long k = 0; k < steps && !err; k++) {
        unsigned locked = locked_set(s, q, v, tau, braked, a1, &err);
        if (err)
            break;
        rk4(s, q, v, a1, tau, h, locked, &err);
        if (!err && s->stops)
            enforce_stops(s, q, v, locked, &err);
    }
    /* the state as Python leaves it, also when a sub-step raised */
    if (write_doubles(args[0], q, n) < 0 || write_doubles(args[1], v, n) < 0)
        return NULL;
    switch (err) {
    case ERR_DOMAIN:
        PyErr_SetString(PyExc_ValueError, "math domain error");
        return NULL;
    case ERR_ZERO:
        PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
        return NULL;
    case ERR_SINGULAR:
        PyErr_SetString(PyExc_ZeroDivisionError, "singular matrix");
        return NULL;
    }
    Py_RETURN_NONE;
}

static int read_sequence(PyObject *seq, double *out, int n, const char *what)
{
    PyObject *fast = PySequence_Fast(seq, what);
    if (fast == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s: %d values expected", what, n);
        Py_DECREF(fast);
        return -1;
    }
    for (int i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast, i));
        if (out[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
    }
    Py_DECREF(fast);
    return 0;
}

static int read_ints(PyObject *seq, int *out, int max, const char *what)
{
    PyObject *fast = PySequence_Fast(seq, what);
    if (fast == NULL)
        return -1;
    Py_ssize_t len = PySequence_Fast_GET_SIZE(fast);
    if (len > max) {
        PyErr_Format(PyExc_ValueError, "%s: at most %d values", what, max);
        Py_DECREF(fast);
        return -1;
    }
    for (Py_ssize_t i = 0; i < len; i++) {
        out[i] = (int)PyLong_AsLong(PySequence_Fast_GET_ITEM(fast, i));
        if (out[i] == -1 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
    }
    Py_DECREF(fast);
    return (int)len;
}

/* Stepper(model, constants, viscous, coulomb, inv_coulomb_velocity, lower, upper, reflected, inv_ratio,
 *         active, blocks, stops) */
static int stepper_init(Stepper *s, PyObject *args, PyObject *kwds)
{
    const char *model;
    PyObject *constants, *fv, *fc, *ivc, *lower, *upper, *ref, *inv_ratio, *active, *blocks;
    int stops;
    if (!PyArg_ParseTuple(args, "sOOOOOOOOOOp", &model, &constants, &fv, &fc, &ivc, &lower, &upper, &ref,
                          &inv_ratio, &active, &blocks, &stops))
        return -1;
    double k[24];
    if (strcmp(model, "scara") == 0) {
        s->model = SCARA;
        s->n = 4;
        if (read_sequence(constants, k, 6, "scara constants") < 0)
            return -1;
    } else if (strcmp(model, "uniq") == 0) {
        s->model = UNIQ;
        s->n = 3;
        if (read_sequence(constants, k, 17, "uniq constants") < 0)
            return -1;
    } else {
        PyErr_Format(PyExc_ValueError, "no compiled dynamics for the plant model %s", model);
        return -1;
    }
    int n = s->n;
    if (read_sequence(fv, s->fv, n, "viscous") < 0 || read_sequence(fc, s->fc, n, "coulomb") < 0
        || read_sequence(ivc, s->ivc, n, "inv_coulomb_velocity") < 0 || read_sequence(lower, s->lower, n, "lower") < 0
        || read_sequence(upper, s->upper, n, "upper") < 0 || read_sequence(ref, s->ref, n, "reflected") < 0
        || read_sequence(inv_ratio, s->inv_ratio, n, "inv_ratio") < 0)
        return -1;
    if ((s->n_active = read_ints(active, s->active, n, "active")) < 0)
        return -1;
    int block_masks[MAX_AXES];
    if ((s->n_blocks = read_ints(blocks, block_masks, n, "blocks")) < 0)
        return -1;
    for (int i = 0; i < s->n_active; i++)
        if (s->active[i] < 0 || s->active[i] >= n) {
            PyErr_Format(PyExc_ValueError, "active axis %d is not one of 0..%d", s->active[i], n - 1);
            return -1;
        }
    for (int i = 0; i < s->n_blocks; i++)
        s->blocks[i] = (unsigned)block_masks[i];
    s->stops = stops;
    s->stop_hits = 0;
    const double *r = s->ref;
    if (s->model == SCARA) {
        ScaraK *c = &s->k.scara;
        c->a = k[0], c->b = k[1], c->c = k[2], c->i4 = k[3], c->mt = k[4], c->weight = k[5];
        /* Scara.kernels */
        c->m22 = c->c + r[1];
        c->d = -c->i4;
        c->m44 = c->i4 + r[3];
        c->dd = c->d * c->d;
        c->c11 = c->m22 * c->m44 - c->dd;
        c->m_quill = c->mt + r[2];
        c->b2 = 2.0 * c->b;
        c->m22d = c->m22 * c->d;
    } else {
        UniqK *c = &s->k.uniq;
        c->I1 = k[0], c->m2 = k[1], c->I2a = k[2], c->I2t = k[3], c->m3 = k[4], c->I3a = k[5], c->I3t = k[6];
        c->Lc2 = k[7], c->L2 = k[8], c->Lc3 = k[9], c->L3 = k[10], c->mp = k[11];
        c->e = k[12], c->g2 = k[13], c->g3 = k[14], c->m22_0 = k[15], c->m23_0 = k[16];
        /* Uniq.kernels */
        c->k2f = 2.0 * (c->I2a - c->I2t);
        c->k3f = 2.0 * (c->I3a - c->I3t);
        c->m33 = c->m23_0 + r[2];
    }
    return 0;
}

static PyMethodDef stepper_methods[] = {
    {"advance", (PyCFunction)(void (*)(void))stepper_advance, METH_FASTCALL,
     "advance(q, v, tau_motor, braked, steps, h): Plant.advance's sub-steps; q and v updated in place"},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef stepper_members[] = {
    {"stop_hits", T_LONGLONG, offsetof(Stepper, stop_hits), READONLY, "impacts on an end stop so far"},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject StepperType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "hil.plant._step.Stepper",
    .tp_basicsize = sizeof(Stepper),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "One plant's constants and its sub-step loop (Plant.advance compiled)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)stepper_init,
    .tp_methods = stepper_methods,
    .tp_members = stepper_members,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "hil.plant._step",
                                    "the compiled sub-step loop of hil.plant.integrator", -1, NULL};

PyMODINIT_FUNC PyInit__step(void)
{
    if (PyType_Ready(&StepperType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&StepperType);
    if (PyModule_AddObject(m, "Stepper", (PyObject *)&StepperType) < 0) {
        Py_DECREF(&StepperType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
