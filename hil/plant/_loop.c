/* The plant process's periods compiled: PlantProcess.step (hil/plant/process.py) in lock-step time, many per
 * call, on hil._native's C API (hil/_native_api.h): the wait for the boundary with the torque frames taken as
 * they come, the drives' silence check, the integration (Plant.advance, called as Python: its RK4 is
 * hil/plant/_step.c) and the shaft frames. The Python side (hil/plant/compiled.py, CompiledPlantLoop) runs
 * it while every driven axis has its torque (no brake engaged) and sets the constants and the state before
 * each call. A frame the loop does not take (a brake frame, a bad one, a torque out of range or for a braked
 * axis) goes back to the Python path before the boundary, where Periodic.wait resumes the same wait; a
 * drive found silent hands the rest of the period to PlantProcess._finish. Bit for bit the Python path's.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#include "../_loop_queue.h"
#include "../_native_api.h"

static const struct hil_native_api *api;

enum { R_BATCH = 0, R_UNTIL = 1, R_FRAMES = 2, R_TAIL = 3, R_BLOCK = 4 };

#define BATCH 256 /* periods per call at most: the loop figures and the state go to Python after each call */
#define MAX_JOINTS 16
#define SHAFT_SIZE 16

typedef struct {
    PyObject_HEAD
    char *base;
    long index_slot;
    uint32_t tid;
    int64_t never;
    uint32_t generation;
    int64_t held_ns;
    long long wakes_flag, reject_flags;
    long gseg;
    PyObject *advance, *q, *v, *tau; /* Plant.advance and its lists */
    /* the joints driven: the torque frame's identifier, the shaft frame's route, 1 / gear ratio */
    int n;
    long long joint[MAX_JOINTS], torque_id[MAX_JOINTS];
    double inverse[MAX_JOINTS];
    struct hil_frame route[MAX_JOINTS];
    int routed[MAX_JOINTS];
    unsigned char shaft[MAX_JOINTS][SHAFT_SIZE];
    int has_out;
    /* constants */
    double origin, period, max_torque;
    long long origin_ns, period_ns; /* Periodic's grid in whole nanoseconds */
    long long lost_after;
    /* state */
    long long index, missed, check_after, heard[MAX_JOINTS], has_heard[MAX_JOINTS];
    double torque[MAX_JOINTS];
    long long periods, overruns, torque_frames;
    double compute_s, compute_max_s;
    /* a period handed to PlantProcess._finish (R_TAIL): its boundary index, the index before, when it woke */
    long long tail_index, tail_before, tail_missed;
    double tail_t0;
    struct lq queue; /* records pulled and not taken (handed to the Python path with held()) */
    int n_rows;
    double rows[BATCH][3];
    long long rows_late[BATCH];
    double late_after;
} PlantLoop;

static double monotonic(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static void PlantLoop_dealloc(PlantLoop *self)
{
    Py_XDECREF(self->advance);
    Py_XDECREF(self->q);
    Py_XDECREF(self->v);
    Py_XDECREF(self->tau);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* PlantLoop(base, index, tid, never, advance, q, v, tau, joints): joints ((joint, torque id, 1 / ratio), ...) */
static int PlantLoop_init(PlantLoop *self, PyObject *args, PyObject *kw)
{
    static char *names[] = {"base", "index", "tid", "never", "advance", "q", "v", "tau", "joints", NULL};
    unsigned long long base;
    unsigned long tid;
    long long never;
    PyObject *advance, *q, *v, *tau, *joints;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "KlkLOO!O!O!O!", names, &base, &self->index_slot, &tid, &never,
                                     &advance, &PyList_Type, &q, &PyList_Type, &v, &PyList_Type, &tau, &PyTuple_Type,
                                     &joints))
        return -1;
    Py_ssize_t n = PyTuple_GET_SIZE(joints);
    if (n > MAX_JOINTS) {
        PyErr_Format(PyExc_ValueError, "at most %d joints", MAX_JOINTS);
        return -1;
    }
    for (Py_ssize_t k = 0; k < n; k++) {
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(joints, k), "LLd", &self->joint[k], &self->torque_id[k],
                              &self->inverse[k]))
            return -1;
        if (self->joint[k] < 0 || self->joint[k] >= PyList_GET_SIZE(q) || PyList_GET_SIZE(q) != PyList_GET_SIZE(v) ||
            PyList_GET_SIZE(q) != PyList_GET_SIZE(tau)) {
            PyErr_SetString(PyExc_ValueError, "a joint outside the plant's state");
            return -1;
        }
    }
    self->n = (int)n;
    self->base = (char *)(uintptr_t)base;
    self->tid = (uint32_t)tid;
    self->never = never;
    Py_XSETREF(self->advance, Py_NewRef(advance));
    Py_XSETREF(self->q, Py_NewRef(q));
    Py_XSETREF(self->v, Py_NewRef(v));
    Py_XSETREF(self->tau, Py_NewRef(tau));
    memset(self->routed, 0, sizeof self->routed);
    if (api == NULL && (api = hil_native_api_import()) == NULL)
        return -1;
    return 0;
}

/* PlantProcess.handle_frame of every frame in ready[]: 1 taken, 0 the Python path's (nothing taken). Their
 * order does not change what they do (each sets its own joint's torque) unless one joint has two: those are
 * taken in order of instant, two at one instant are the Python path's (its key orders them). */
static int take_frames(PlantLoop *p)
{
    int joint_of[LQ_MAX];
    for (int i = 0; i < p->queue.n_ready; i++) {
        const struct hil_record *r = &p->queue.ready[i];
        int k = -1;
        for (int j = 0; j < p->n; j++)
            if (p->torque_id[j] == r->arb)
                k = j;
        if (k < 0 || r->gseg != p->gseg || (r->flags & p->reject_flags) || r->length != 8)
            return 0;
        double torque;
        memcpy(&torque, r->data, 8);
        if (!(fabs(torque) <= p->max_torque))
            return 0;
        for (int m = 0; m < i; m++)
            if (joint_of[m] == k && p->queue.ready[m].t == r->t)
                return 0;
        joint_of[i] = k;
    }
    /* in order of instant: a joint's later frame wins */
    for (int pass = 0; pass < p->queue.n_ready; pass++) {
        int best = -1;
        for (int i = 0; i < p->queue.n_ready; i++)
            if (joint_of[i] >= 0 && (best < 0 || p->queue.ready[i].t < p->queue.ready[best].t))
                best = i;
        double torque;
        memcpy(&torque, p->queue.ready[best].data, 8);
        int k = joint_of[best];
        p->torque[k] = torque;
        p->heard[k] = p->index, p->has_heard[k] = 1;
        p->torque_frames += 1;
        joint_of[best] = -1;
    }
    p->queue.n_ready = 0;
    return 1;
}

/* the shaft frames of the last period, routed, if not written yet: how many */
static int shaft_frames(PlantLoop *p, struct hil_frame *frames)
{
    if (!p->has_out)
        return 0;
    for (int k = 0; k < p->n; k++) {
        frames[k] = p->route[k];
        frames[k].data = p->shaft[k];
        frames[k].len = SHAFT_SIZE;
        frames[k].dlc = SHAFT_SIZE;
    }
    return p->n;
}

/* Periodic.wait's loop ``while (msg := recv_until(deadline)) is not None: on_frame(msg)``: 0 at the deadline,
 * -1 an exception, -(10 + reason) to hand back */
static int wait_boundary(PlantLoop *p, PyObject *alive, double deadline)
{
    for (;;) {
        int first;
        if ((api->pending(p->base, p->index_slot) || lq_due_later(&p->queue, p->held_ns)) &&
            lq_pull(api, p->base, p->index_slot, p->held_ns, &p->queue, &first) < 0)
            return -(10 + R_FRAMES);
        if (p->queue.n_ready) {
            if (!take_frames(p))
                return -(10 + R_FRAMES);
            continue;
        }
        double now = (double)p->held_ns / 1e9;
        double timeout = deadline - now;
        if (!(timeout > 0.0))
            return 0;
        double ns = nearbyint(timeout * 1e9);
        int64_t wake = p->held_ns + (ns > 1.0 ? (int64_t)ns : 1);
        struct hil_frame frames[MAX_JOINTS];
        int written;
        int status = lq_wait(api, p->base, p->tid, p->index_slot, wake, &p->queue, p->never, p->wakes_flag,
                             p->generation, frames, shaft_frames(p, frames), alive, &p->held_ns, &written);
        if (written)
            p->has_out = 0;
        if (status != 0)
            return status < 0 ? -1 : -(10 + R_BLOCK);
    }
}

/* the torques into the plant's list (PlantProcess._apply_torque sets them there) */
static int put_torques(PlantLoop *p)
{
    for (int k = 0; k < p->n; k++) {
        PyObject *x = PyFloat_FromDouble(p->torque[k]);
        if (x == NULL || PyList_SetItem(p->tau, (Py_ssize_t)p->joint[k], x) < 0)
            return -1;
    }
    return 0;
}

/* run(until_s, alive, generation) -> reason */
static PyObject *PlantLoop_run(PlantLoop *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "run(until_s, alive, generation)");
        return NULL;
    }
    double until = args[0] == Py_None ? INFINITY : PyFloat_AsDouble(args[0]);
    PyObject *alive = args[1];
    self->generation = (uint32_t)PyLong_AsUnsignedLong(args[2]);
    if (PyErr_Occurred())
        return NULL;
    for (int k = 0; k < self->n; k++)
        if (!self->routed[k]) {
            PyErr_SetString(PyExc_ValueError, "a shaft frame without its route");
            return NULL;
        }
    self->n_rows = 0;
    lq_clear(&self->queue);
    int reason = R_BATCH;
    while (self->n_rows < BATCH) {
        double now = (double)self->held_ns / 1e9;
        if (now >= until) {
            reason = R_UNTIL;
            break;
        }
        /* Periodic.wait */
        long long before = self->index, target = self->index + 1;
        long long late = (long long)floor((now - self->origin) / self->period + 1e-9);
        long long missed = 0;
        if (late > target) {
            missed = late - target;
            target = late;
        }
        double deadline = (double)(self->origin_ns + target * self->period_ns) / 1e9; /* Periodic.deadline */
        int r = wait_boundary(self, alive, deadline);
        if (r == -1)
            goto fail;
        if (r < -1) {
            reason = -r - 10;
            break;
        }
        self->index = target;
        self->missed += missed;
        double t0 = monotonic();
        /* PlantProcess._check_drives */
        int heard_any = 0;
        for (int k = 0; k < self->n; k++)
            heard_any |= (int)self->has_heard[k];
        if (target > self->check_after && heard_any) {
            long long first = 0;
            int live = 0;
            for (int k = 0; k < self->n; k++) {
                if (!self->has_heard[k])
                    continue;
                if (target - self->heard[k] > self->lost_after) { /* a drive went silent: the Python path's */
                    self->tail_index = target, self->tail_before = before, self->tail_t0 = t0;
                    self->tail_missed = missed;
                    reason = R_TAIL;
                    goto done;
                }
                if (!live || self->heard[k] < first)
                    first = self->heard[k];
                live = 1;
            }
            self->check_after = live ? first + self->lost_after : target;
        }
        /* Plant.advance, then the shaft frames of the new state */
        if (put_torques(self) < 0)
            goto fail;
        PyObject *dt = PyFloat_FromDouble((double)(target - before) * self->period);
        PyObject *res = dt == NULL ? NULL : PyObject_CallOneArg(self->advance, dt);
        Py_XDECREF(dt);
        if (res == NULL)
            goto fail;
        Py_DECREF(res);
        for (int k = 0; k < self->n; k++) {
            double q = PyFloat_AsDouble(PyList_GET_ITEM(self->q, (Py_ssize_t)self->joint[k]));
            double v = PyFloat_AsDouble(PyList_GET_ITEM(self->v, (Py_ssize_t)self->joint[k]));
            if (PyErr_Occurred())
                goto fail;
            double angle = q * self->inverse[k], velocity = v * self->inverse[k];
            memcpy(self->shaft[k], &angle, 8);
            memcpy(self->shaft[k] + 8, &velocity, 8);
        }
        self->has_out = 1;
        struct hil_frame frames[MAX_JOINTS]; /* paced: the shaft frames go out now (PlantProcess.publish) */
        int written, status = lq_send_now(api, self->base, self->tid, self->index_slot, self->generation, frames,
                                          shaft_frames(self, frames), &self->held_ns, &written);
        if (written)
            self->has_out = 0;
        double done_t = monotonic(), spent = done_t - t0;
        self->periods += target - before;
        self->overruns += missed;
        self->compute_s += spent;
        if (spent > self->compute_max_s)
            self->compute_max_s = spent;
        double *row = self->rows[self->n_rows];
        row[0] = deadline, row[1] = spent, row[2] = done_t;
        self->rows_late[self->n_rows] = (double)self->held_ns / 1e9 - deadline > self->late_after;
        self->n_rows += 1;
        if (status < 0)
            goto fail;
        if (status > 0) {
            reason = R_BLOCK;
            break;
        }
    }
done:
    if (put_torques(self) < 0)
        return NULL;
    return PyLong_FromLong(reason);
fail:
    put_torques(self);
    return NULL;
}

/* ---- what the Python side reads and sets ----------------------------------------------------------------- */

/* held() -> (due records in order, later records): what run() pulled and did not take */
static PyObject *PlantLoop_held(PlantLoop *self, PyObject *unused) { return lq_held(&self->queue); }

/* take_outbox() -> [shaft frame data of each joint] or []: the frames of this instant not yet written */
static PyObject *PlantLoop_take_outbox(PlantLoop *self, PyObject *unused)
{
    PyObject *list = PyList_New(0);
    for (int k = 0; list != NULL && self->has_out && k < self->n; k++) {
        PyObject *b = PyBytes_FromStringAndSize((const char *)self->shaft[k], SHAFT_SIZE);
        if (b == NULL || PyList_Append(list, b) < 0) {
            Py_XDECREF(b);
            Py_DECREF(list);
            return NULL;
        }
        Py_DECREF(b);
    }
    self->has_out = 0;
    return list;
}

/* route(k, targets, arb, flags): joint k's shaft frame */
static PyObject *PlantLoop_route(PlantLoop *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (lq_route(api, args, nargs, self->n, self->gseg, self->route, self->routed) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* per joint: torque(k) -> (torque, heard or None); torque(k, (torque, heard or None)) sets them */
static PyObject *PlantLoop_joint(PlantLoop *self, PyObject *args)
{
    int k;
    PyObject *value = NULL;
    if (!PyArg_ParseTuple(args, "i|O", &k, &value))
        return NULL;
    if (k < 0 || k >= self->n)
        return PyErr_Format(PyExc_ValueError, "joint index out of range");
    if (value == NULL) {
        if (self->has_heard[k])
            return Py_BuildValue("(dL)", self->torque[k], self->heard[k]);
        return Py_BuildValue("(dO)", self->torque[k], Py_None);
    }
    double torque;
    PyObject *heard;
    if (!PyArg_ParseTuple(value, "dO", &torque, &heard))
        return NULL;
    self->torque[k] = torque;
    self->has_heard[k] = heard != Py_None;
    self->heard[k] = heard == Py_None ? 0 : PyLong_AsLongLong(heard);
    if (PyErr_Occurred())
        return NULL;
    Py_RETURN_NONE;
}

static PyObject *PlantLoop_rows(PlantLoop *self, PyObject *unused)
{
    return lq_rows(self->rows, self->rows_late, self->n_rows);
}

#define M(name, type) {#name, type, offsetof(PlantLoop, name), 0, NULL}
static PyMemberDef PlantLoop_members[] = {
    M(held_ns, T_LONGLONG), M(wakes_flag, T_LONGLONG), M(reject_flags, T_LONGLONG), M(gseg, T_LONG),
    M(origin, T_DOUBLE), M(period, T_DOUBLE), M(origin_ns, T_LONGLONG), M(period_ns, T_LONGLONG), M(max_torque, T_DOUBLE), M(lost_after, T_LONGLONG),
    M(index, T_LONGLONG), M(missed, T_LONGLONG), M(check_after, T_LONGLONG), M(periods, T_LONGLONG),
    M(overruns, T_LONGLONG), M(torque_frames, T_LONGLONG), M(compute_s, T_DOUBLE), M(compute_max_s, T_DOUBLE),
    M(tail_index, T_LONGLONG), M(tail_before, T_LONGLONG), M(tail_missed, T_LONGLONG), M(tail_t0, T_DOUBLE), M(late_after, T_DOUBLE),
    {NULL}};

static PyMethodDef PlantLoop_methods[] = {
    {"run", (PyCFunction)(void (*)(void))PlantLoop_run, METH_FASTCALL, "periods until a batch, until_s or a hand-over"},
    {"held", (PyCFunction)PlantLoop_held, METH_NOARGS, "the records pulled and not taken"},
    {"take_outbox", (PyCFunction)PlantLoop_take_outbox, METH_NOARGS, "the shaft frames not yet written"},
    {"route", (PyCFunction)(void (*)(void))PlantLoop_route, METH_FASTCALL, "a shaft frame's route"},
    {"joint", (PyCFunction)PlantLoop_joint, METH_VARARGS, "a joint's held torque and its drive's last period"},
    {"rows", (PyCFunction)PlantLoop_rows, METH_NOARGS, "the loop figures of the last run()"},
    {NULL}};

static PyTypeObject PlantLoopType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "hil.plant._loop.PlantLoop",
    .tp_basicsize = sizeof(PlantLoop),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "PlantProcess's periods, compiled (hil/plant/compiled.py drives it)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)PlantLoop_init,
    .tp_dealloc = (destructor)PlantLoop_dealloc,
    .tp_methods = PlantLoop_methods,
    .tp_members = PlantLoop_members,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "hil.plant._loop", "The plant process's loop, compiled",
                                    -1, NULL};

PyMODINIT_FUNC PyInit__loop(void)
{
    if (PyType_Ready(&PlantLoopType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    if (PyModule_AddObjectRef(m, "PlantLoop", (PyObject *)&PlantLoopType) < 0 ||
        PyModule_AddIntConstant(m, "R_BATCH", R_BATCH) < 0 || PyModule_AddIntConstant(m, "R_UNTIL", R_UNTIL) < 0 ||
        PyModule_AddIntConstant(m, "R_FRAMES", R_FRAMES) < 0 || PyModule_AddIntConstant(m, "R_TAIL", R_TAIL) < 0 ||
        PyModule_AddIntConstant(m, "R_BLOCK", R_BLOCK) < 0 ||
        PyModule_AddIntConstant(m, "MAX_JOINTS", MAX_JOINTS) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
