/* The records a compiled node loop has pulled from its ring and not taken yet: RingPort's ready queue and
 * future heap (hil/bus/ring.py), in C, for the loops on hil._native's C API (hil/servo_drive/_loop.c,
 * hil/joint_card/_loop.c, hil/plant/_loop.c). Each loop orders what it pulls by its own rule; what it hands
 * back goes to the port as RingPort.take_back takes it (lq_held); its loop figures to hil.loopstats
 * (lq_rows). */
#ifndef HIL_LOOP_QUEUE_H
#define HIL_LOOP_QUEUE_H
#include <Python.h>
#include <errno.h>
#include <string.h>

#include "_native_api.h"

#define LQ_MAX 32

struct lq {
    struct hil_record ready[LQ_MAX]; /* due by the client's instant, in the order taken */
    int n_ready, next_ready;          /* next_ready: the first not taken yet */
    struct hil_record later[LQ_MAX]; /* stamped after that instant: due at a later one */
    int n_later;
};

static inline void lq_clear(struct lq *q) { q->n_ready = q->next_ready = q->n_later = 0; }

/* The ring's records to ready[] (those due by ``held``) and later[]; the later ones now due join ready[]
 * after them; the ones taken leave first. *first: where the records of this pull begin in ready[]. 0, or -1
 * when more than fit or the slot was overrun: the Python path takes what is held. */
static inline int lq_pull(const struct hil_native_api *api, char *base, long slot, int64_t held, struct lq *q,
                          int *first)
{
    if (q->next_ready > 0) {
        memmove(q->ready, q->ready + q->next_ready, sizeof q->ready[0] * (size_t)(q->n_ready - q->next_ready));
        q->n_ready -= q->next_ready;
        q->next_ready = 0;
    }
    *first = q->n_ready;
    uint64_t n = api->pending(base, slot);
    if (n == UINT64_MAX || n + (uint64_t)q->n_ready + (uint64_t)q->n_later > LQ_MAX)
        return -1;
    for (uint64_t k = 0; k < n; k++) {
        struct hil_record r;
        api->peek(base, slot, k, &r);
        if (r.t > held)
            q->later[q->n_later++] = r;
        else
            q->ready[q->n_ready++] = r;
    }
    api->take(base, slot, n);
    for (int k = 0; k < q->n_later;) {
        if (q->later[k].t <= held) {
            q->ready[q->n_ready++] = q->later[k];
            q->later[k] = q->later[--q->n_later];
        } else {
            k++;
        }
    }
    return 0;
}

/* a record held for later is due by ``held`` */
static inline int lq_due_later(const struct lq *q, int64_t held)
{
    for (int k = 0; k < q->n_later; k++)
        if (q->later[k].t <= held)
            return 1;
    return 0;
}

/* RingPort._pending_wake: the instant of the first waking frame held for later (``never``: none) */
static inline int64_t lq_pending_wake(const struct lq *q, int64_t never, long long wakes)
{
    int64_t first = never;
    for (int k = 0; k < q->n_later; k++)
        if ((q->later[k].flags & wakes) && (first == never || q->later[k].t < first))
            first = q->later[k].t;
    return first;
}

/* a record as RingPort holds one: (t, seq, arb, flags, dlc, gseg, sender, length, data) */
static inline PyObject *lq_record(const struct hil_record *r)
{
    return Py_BuildValue("(LKkiiiiiy#)", (long long)r->t, (unsigned long long)r->seq, (unsigned long)r->arb, r->flags,
                         r->dlc, r->gseg, r->sender, r->length, (const char *)r->data, (Py_ssize_t)r->length);
}

/* RingPort's records (lq_record's tuples), all due, into ready[] in the order given: what the Python path
 * pulled and has not taken, for a paced loop to take before its ring's (RingPort.take_due). 0, or -1 with an
 * exception set (more than fit, or not a record); the queue is cleared first. */
static inline int lq_put_due(struct lq *q, PyObject *records)
{
    lq_clear(q);
    PyObject *seq = PySequence_Fast(records, "records: a sequence of ring records");
    if (seq == NULL)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n > LQ_MAX) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%zd records: a loop holds %d", n, LQ_MAX);
        return -1;
    }
    for (Py_ssize_t k = 0; k < n; k++) {
        struct hil_record *r = &q->ready[k];
        long long t;
        unsigned long long sq;
        unsigned long arb;
        PyObject *data;
        char *bytes;
        Py_ssize_t len;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, k), "LKkiiiiiO!", &t, &sq, &arb, &r->flags, &r->dlc,
                              &r->gseg, &r->sender, &r->length, &PyBytes_Type, &data) ||
            PyBytes_AsStringAndSize(data, &bytes, &len) < 0 || len > (Py_ssize_t)sizeof r->data) {
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "a record's data longer than a frame's");
            Py_DECREF(seq);
            lq_clear(q);
            return -1;
        }
        r->t = (int64_t)t, r->seq = (uint64_t)sq, r->arb = (uint32_t)arb;
        memcpy(r->data, bytes, (size_t)len);
        q->n_ready = (int)k + 1;
    }
    Py_DECREF(seq);
    return 0;
}

/* (the records due and not taken, in order, the ones held for later), for RingPort.take_back; cleared */
static inline PyObject *lq_held(struct lq *q)
{
    PyObject *due = PyList_New(0), *later = PyList_New(0);
    for (int pass = 0; due != NULL && later != NULL && pass < 2; pass++) {
        int from = pass ? 0 : q->next_ready, to = pass ? q->n_later : q->n_ready;
        for (int k = from; k < to; k++) {
            PyObject *rec = lq_record(pass ? &q->later[k] : &q->ready[k]);
            if (rec == NULL || PyList_Append(pass ? later : due, rec) < 0) {
                Py_XDECREF(rec);
                Py_CLEAR(due);
                break;
            }
            Py_DECREF(rec);
        }
    }
    if (due == NULL || later == NULL) {
        Py_XDECREF(due);
        Py_XDECREF(later);
        return NULL;
    }
    lq_clear(q);
    return Py_BuildValue("(NN)", due, later);
}

/* A wait's status as the loops take it: block's or wait_wall's (``paced``) 0, -2/-3 (the fast path refused),
 * a lock errno, or wait_wall's -1 (an exception) -> 0 with *written set, 1, or -1 with an exception set. */
static inline int lq_result(int status, int paced, int *written)
{
    if (status == -1 && paced)
        return -1;
    if (status < 0)
        return 1;
    if (status > 0) {
        errno = status;
        PyErr_SetFromErrno(PyExc_OSError);
        return -1;
    }
    *written = 1;
    return 0;
}

/* One wait of a loop (RingPort.wait_lockstep, or RingPort.wait_wall on a paced bus): ``frames`` (n) are written
 * with it; it lasts until bus ns ``wake`` or the first waking frame (one held for later included), and *held
 * gets the bus clock it woke at; *written whether the frames went out (the caller's outbox is then empty,
 * whatever follows). 0; 1 when the frames cannot take the fast path (nothing written, no wait: the Python
 * path writes them); -1 with an exception set (a lock error, alive() or a signal handler raised). */
static inline int lq_wait(const struct hil_native_api *api, char *base, uint32_t tid, long slot, int64_t wake,
                          const struct lq *q, int64_t never, long long wakes, uint32_t generation,
                          struct hil_frame *frames, int n, PyObject *alive, int64_t *held, int *written)
{
    uint32_t blocked = 0, expected = 0, word = 0;
    *written = 0;
    int64_t pending = lq_pending_wake(q, never, wakes);
    int paced = !api->lockstep(base);
    int status = paced ? api->wait_wall(base, tid, slot, pending != never && pending < wake ? pending : wake,
                                        generation, frames, n, alive, held)
                       : api->block(base, tid, slot, wake, pending, generation, frames, n, &blocked, &expected, &word);
    int result = lq_result(status, paced, written);
    if (result != 0 || paced)
        return result;
    if (blocked && api->sleep_on_clock(base, slot, expected, word, alive) < 0)
        return -1;
    *held = api->now_ns(base);
    return PyErr_CheckSignals() < 0 ? -1 : 0;
}

/* A loop on a paced bus writes the frames of a step as soon as the step is done, as a Python send would (a
 * lock-step loop's go with its next wait: nobody can see them before). A loop catching up after a stall takes
 * several steps without a wait between them, each step's frames out before the next. 0 (*written: whether
 * frames went out); 1 when they cannot take the fast path (nothing written: the Python path writes them); -1
 * with an exception set. *held gets the bus clock after the write. */
static inline int lq_send_now(const struct hil_native_api *api, char *base, uint32_t tid, long slot,
                              uint32_t generation, struct hil_frame *frames, int n, int64_t *held, int *written)
{
    *written = 0;
    if (n == 0 || api->lockstep(base))
        return 0;
    return lq_result(api->wait_wall(base, tid, slot, INT64_MIN, generation, frames, n, NULL, held), 1, written);
}

/* route(kind, targets or None, arb, flags) of a loop that sends ``count`` kinds of frame: the frame of kind
 * ``kind`` goes to ``targets`` (SharedBus.native_routes's) on segment ``gseg`` (None: it is not sent). The
 * kind, or -1 with an exception set. */
static inline long lq_route(const struct hil_native_api *api, PyObject *const *args, Py_ssize_t nargs, long count,
                            long gseg, struct hil_frame *routes, int *routed)
{
    long kind;
    if (nargs != 4 || (kind = PyLong_AsLong(args[0])) < 0 || kind >= count) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "route(kind, targets, arb, flags): kind out of range");
        return -1;
    }
    routed[kind] = 0;
    if (args[1] == Py_None)
        return kind;
    struct hil_frame *f = &routes[kind];
    if (api->parse_targets(args[1], f) < 0)
        return -1;
    f->gseg = gseg;
    f->arb = (uint32_t)PyLong_AsUnsignedLong(args[2]);
    f->flags = PyLong_AsLong(args[3]);
    if (PyErr_Occurred())
        return -1;
    routed[kind] = 1;
    return kind;
}

/* a loop's figures of its last run(), [(instant, spent, done, late), ...] (hil.loopstats.record_rows's rows) */
static inline PyObject *lq_rows(double (*rows)[3], const long long *late, int n)
{
    PyObject *list = PyList_New(n);
    for (int k = 0; list != NULL && k < n; k++) {
        PyObject *row = Py_BuildValue("(dddO)", rows[k][0], rows[k][1], rows[k][2], late[k] ? Py_True : Py_False);
        if (row == NULL) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, k, row);
    }
    return list;
}

#endif
