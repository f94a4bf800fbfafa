/* hil._native: the shared-memory bus's accelerator, the same protocol as its pure-Python path.
 *
 * This file: the ring transport's send, pull, lock-step block and clock, under the bus's PI lock (the
 * kernel's PI-futex protocol, so a process on the ctypes path shares it: an uncontended lock or unlock
 * is one compare-and-swap), and the module's table. hil/_native_futex.c: hil.futex's lock, unlock, wait
 * and wake; hil/_native_messages.c: the received frames' can.Message and the lock-step sort key.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <errno.h>
#include <linux/futex.h>
#include <stdint.h>
#include <string.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

#include "_native.h"
#include "_native_api.h"

/* ---- the bus rings (hil/bus/ring.py): the same operations as its pure-Python path ----------------
 * The layout is not restated here: hil/bus/ring.py passes every offset from its declaration
 * (hil/bus/shm.py) to configure() before the first call. */
enum { H_LOCK, H_RUNNING, H_GENERATION, H_NOW, H_QUANTUM, H_EPOCH, H_FRAMES, H_NRULES, H_HOLD, H_MODE,
       S_STATE, S_TIMED, S_BLOCKED, S_WAITING, S_FUTEX, S_OVERRUN, S_BUSOFF, S_WAKE_AT, S_DUE_AT, S_SUBMITTED,
       S_DELIVERED, S_HEAD, S_TAIL,
       L_SLOTS, L_SLOT_SIZE, L_MAX_SLOTS, L_RINGS, L_RING_BYTES, L_RING_RECORDS, L_RECORD_SIZE,
       R_T, R_SEQ, R_ARB, R_FLAGS, R_DLC, R_GSEG, R_SENDER, R_LENGTH, R_DATA, R_DATA_SIZE,
       F_WAKES, F_LOCKSTEP, H_CLOCK_WORDS,
       S_RECEIVE_OWN, S_NFILTERS, S_NWAKE, S_SEGMENTS, S_FILTERS, S_WAKE, FILTER_SIZE, FILTER_CAN_ID,
       FILTER_CAN_MASK, FILTER_EXTENDED, V_ACCEPT_ALL, V_ACTIVE, F_OWN, F_EXTENDED, N_OFFSETS };
static long off[N_OFFSETS];
static int configured = 0;
#define WAKE_MAX 256 /* slots to wake after an unlock; one missed here is seen at its 0.5 s re-check */

#define U32(base, o) (*(volatile uint32_t *)((char *)(base) + (o)))
#define I64(base, o) (*(volatile int64_t *)((char *)(base) + (o)))
#define U64(base, o) (*(volatile uint64_t *)((char *)(base) + (o)))
#define SLOT(base, i) ((char *)(base) + off[L_SLOTS] + (long)(i) * off[L_SLOT_SIZE])
#define RING(base, i) ((char *)(base) + off[L_RINGS] + (long)(i) * off[L_RING_BYTES])

static PyObject *native_configure(PyObject *self, PyObject *arg)
{
    if (!PyTuple_Check(arg) || PyTuple_GET_SIZE(arg) != N_OFFSETS) {
        PyErr_Format(PyExc_ValueError, "configure() takes a tuple of %d offsets", (int)N_OFFSETS);
        return NULL;
    }
    for (int i = 0; i < N_OFFSETS; i++) {
        off[i] = PyLong_AsLong(PyTuple_GET_ITEM(arg, i));
        if (PyErr_Occurred())
            return NULL;
    }
    if (off[L_MAX_SLOTS] > HIL_MAX_TARGETS) { /* a frame's targets (struct hil_frame) hold every slot */
        PyErr_Format(PyExc_ValueError, "configure(): %ld slots, a frame holds at most %d targets", off[L_MAX_SLOTS],
                     HIL_MAX_TARGETS);
        return NULL;
    }
    configured = 1;
    Py_RETURN_NONE;
}

/* Take the PI lock: a few hundred tries while the owner is likely running on another core, then the
 * kernel (which boosts the owner if we are real-time). Returns 0 or an errno. */
static unsigned long long lock_fast, lock_spun, lock_slept, wakes_sent;

static int bus_lock(uint32_t *word, uint32_t tid)
{
    for (int spin = 0; spin < 100; spin++) { /* ~5 us: the owner holds it for about one */
        uint32_t expected = 0;
        if (__atomic_compare_exchange_n(word, &expected, tid, 0, __ATOMIC_ACQUIRE, __ATOMIC_RELAXED)) {
            if (spin)
                lock_spun++;
            else
                lock_fast++;
            return 0;
        }
#if defined(__x86_64__) || defined(__i386__)
        __builtin_ia32_pause();
#endif
    }
    lock_slept++;
    for (;;) {
        long r;
        int err = 0;
        Py_BEGIN_ALLOW_THREADS
        r = sys_futex(word, FUTEX_LOCK_PI, 0, NULL);
        if (r == -1)
            err = errno;
        Py_END_ALLOW_THREADS
        if (err != EINTR && err != EAGAIN)
            return err;
    }
}

static void bus_unlock(uint32_t *word, uint32_t tid)
{
    uint32_t expected = tid;
    if (!__atomic_compare_exchange_n(word, &expected, 0, 0, __ATOMIC_RELEASE, __ATOMIC_RELAXED))
        sys_futex(word, FUTEX_UNLOCK_PI, 0, NULL);
}

static int64_t monotonic_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* The lock-step clock (lock held): ring.py SharedBus.advance(). Slots to wake go to wake[]. */
static int advance(char *base, int *wake, int nwake, uint32_t *masks)
{
    int max_slots = (int)off[L_MAX_SLOTS];
    while (!U32(base, off[H_HOLD]) && U32(base, off[H_RUNNING]) == 0) {
        int64_t next = -1;
        for (int i = 0; i < max_slots; i++) {
            char *s = SLOT(base, i);
            if (U32(s, off[S_STATE]) != 1)
                continue;
            int64_t due = I64(s, off[S_DUE_AT]);
            if (due >= 0 && (next < 0 || due < next))
                next = due;
            if (U32(s, off[S_TIMED]) && U32(s, off[S_BLOCKED])) {
                int64_t w = I64(s, off[S_WAKE_AT]);
                if (w >= 0 && (next < 0 || w < next))
                    next = w;
            }
        }
        if (next < 0)
            return nwake;
        int64_t now = I64(base, off[H_NOW]);
        if (next > now)
            I64(base, off[H_NOW]) = now = next;
        for (int i = 0; i < max_slots; i++) {
            char *s = SLOT(base, i);
            if (U32(s, off[S_STATE]) != 1)
                continue;
            int64_t due = I64(s, off[S_DUE_AT]);
            int is_due = due >= 0 && due <= now;
            if (U32(s, off[S_TIMED]) && U32(s, off[S_BLOCKED])) {
                int64_t w = I64(s, off[S_WAKE_AT]);
                if (is_due || (w >= 0 && w <= now)) {
                    U32(s, off[S_BLOCKED]) = 0;
                    I64(s, off[S_WAKE_AT]) = -1;
                    I64(s, off[S_DUE_AT]) = -1;
                    U32(base, off[H_RUNNING]) += 1;
                    U32(s, off[S_FUTEX]) += 1;
                    masks[i / 32] |= 1u << (i % 32); /* woken together, by one FUTEX_WAKE_BITSET */
                }
            } else if (is_due) {
                I64(s, off[S_DUE_AT]) = -1;
                if (U32(s, off[S_WAITING])) {
                    U32(s, off[S_WAITING]) = 0;
                    U32(s, off[S_FUTEX]) += 1;
                    if (nwake < WAKE_MAX)
                        wake[nwake++] = i;
                }
            }
        }
    }
    for (int g = 0; g < 2; g++)
        if (masks[g])
            U32(base, off[H_CLOCK_WORDS] + 4 * g) += 1;
    return nwake;
}

/* Wake the slots advance() made due: the timed ones by clock-word bits, the others one by one. ``except``
 * is the caller's slot (or -1): it is not asleep but here, so neither its bit nor its futex is woken (a
 * timed client whose own wait made the clock move to its next instant makes no system call at all). */
static void wake_slots(char *base, const int *wake, int nwake, int except, const uint32_t *masks)
{
    for (int g = 0; masks != NULL && g < 2; g++) {
        uint32_t bits = masks[g];
        if (except >= 0 && except / 32 == g)
            bits &= ~(1u << (except % 32));
        if (bits) {
            wakes_sent++;
            syscall(SYS_futex, (uint32_t *)(base + off[H_CLOCK_WORDS] + 4 * g), FUTEX_WAKE_BITSET, 0x7FFFFFFF, NULL, NULL,
                    bits);
        }
    }
    for (int k = 0; k < nwake; k++)
        if (wake[k] != except && ++wakes_sent)
            sys_futex((uint32_t *)(SLOT(base, wake[k]) + off[S_FUTEX]), FUTEX_WAKE, 0x7FFFFFFF, NULL);
}

static int parse_base(PyObject *obj, char **base)
{
    if (!configured) {
        PyErr_SetString(PyExc_RuntimeError, "hil._native.configure() was not called");
        return -1;
    }
    unsigned long long a = PyLong_AsUnsignedLongLong(obj);
    if (a == (unsigned long long)-1 && PyErr_Occurred())
        return -1;
    *base = (char *)(uintptr_t)a;
    return 0;
}

/* One frame to write (struct hil_frame, hil/_native_api.h) and the buffer its data came from. */
struct frame {
    struct hil_frame f;
    Py_buffer data;
};

/* A route's targets, ((slot index, extra flags), ...) as SharedBus.native_routes holds them, into *f;
 * 0, or -1 with an exception set. */
static int hil_parse_targets(PyObject *targets, struct hil_frame *f)
{
    if (!PyTuple_Check(targets)) {
        PyErr_SetString(PyExc_TypeError, "frame targets must be a tuple");
        return -1;
    }
    f->ntargets = (int)PyTuple_GET_SIZE(targets);
    if (f->ntargets > HIL_MAX_TARGETS)
        f->ntargets = HIL_MAX_TARGETS;
    for (int k = 0; k < f->ntargets; k++) {
        PyObject *t = PyTuple_GET_ITEM(targets, k);
        if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != 2) {
            PyErr_SetString(PyExc_TypeError, "a frame target is (slot index, extra flags)");
            return -1;
        }
        f->index[k] = (int)PyLong_AsLong(PyTuple_GET_ITEM(t, 0));
        f->extra[k] = (int)PyLong_AsLong(PyTuple_GET_ITEM(t, 1));
    }
    return PyErr_Occurred() ? -1 : 0;
}

/* Fill *f from (targets, gseg, arb, flags, dlc, data); 0, or -1 with an exception set. */
static int parse_frame(PyObject *targets, PyObject *gseg, PyObject *arb, PyObject *flags, PyObject *dlc,
                       PyObject *data, struct frame *f)
{
    if (hil_parse_targets(targets, &f->f) < 0)
        return -1;
    f->f.gseg = PyLong_AsLong(gseg);
    f->f.arb = (uint32_t)PyLong_AsUnsignedLong(arb);
    f->f.flags = PyLong_AsLong(flags);
    f->f.dlc = PyLong_AsLong(dlc);
    if (PyErr_Occurred())
        return -1;
    if (PyObject_GetBuffer(data, &f->data, PyBUF_SIMPLE) < 0)
        return -1;
    if (f->data.len > off[R_DATA_SIZE]) {
        PyBuffer_Release(&f->data);
        PyErr_SetString(PyExc_ValueError, "frame data of more than 64 bytes");
        return -1;
    }
    f->f.data = f->data.buf;
    f->f.len = f->data.len;
    return 0;
}

#define OUTBOX 32 /* frames a timed client writes with one wait at most (ring.py OUTBOX) */

/* A timed client's frames of this instant, a list of (targets, gseg, arb, flags, dlc, data), into f[] (whose
 * buffers the caller releases) and frames[]: how many, or -1 with an exception set (none held then). */
static int parse_outbox(PyObject *list, struct frame *f, struct hil_frame *frames)
{
    if (!PyList_Check(list) || PyList_GET_SIZE(list) > OUTBOX) {
        PyErr_SetString(PyExc_ValueError, "frames must be a list of at most 32");
        return -1;
    }
    int n = (int)PyList_GET_SIZE(list);
    memset(frames, 0, sizeof frames[0]); /* (n may be 0: -Wmaybe-uninitialized) */
    for (int i = 0; i < n; i++) {
        PyObject *t = PyList_GET_ITEM(list, i);
        if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != 6 ||
            parse_frame(PyTuple_GET_ITEM(t, 0), PyTuple_GET_ITEM(t, 1), PyTuple_GET_ITEM(t, 2),
                        PyTuple_GET_ITEM(t, 3), PyTuple_GET_ITEM(t, 4), PyTuple_GET_ITEM(t, 5), &f[i]) < 0) {
            for (int j = 0; j < i; j++)
                PyBuffer_Release(&f[j].data);
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_TypeError, "a frame is (targets, gseg, arb, flags, dlc, data)");
            return -1;
        }
        frames[i] = f[i].f;
    }
    return n;
}

/* ring.py's _accepts: a slot's filter list (count ACCEPT_ALL: every frame) takes the identifier */
static int accepts(const char *filters, int32_t count, uint32_t arb, int extended)
{
    if (count == (int32_t)off[V_ACCEPT_ALL])
        return 1;
    int32_t room = (int32_t)((off[S_WAKE] - off[S_FILTERS]) / off[FILTER_SIZE]); /* MAX_FILTERS: a count the
                                                                                  * server never writes */
    if (count > room)
        count = room;
    for (int32_t i = 0; i < count; i++) {
        const char *f = filters + (long)i * off[FILTER_SIZE];
        int32_t ext = *(const int32_t *)(f + off[FILTER_EXTENDED]);
        if (ext >= 0 && (ext != 0) != (extended != 0))
            continue;
        if (((arb ^ *(const uint32_t *)(f + off[FILTER_CAN_ID])) & *(const uint32_t *)(f + off[FILTER_CAN_MASK])) == 0)
            return 1;
    }
    return 0;
}

/* Lock held: a frame's targets for the routing generation now (SharedBus.route, the same steps in the same
 * order): after a client joined, left or changed its filters, the sender need not rebuild its routes in
 * Python before its frame can go out (that took 100-300 us on the first frames after a tool attached). */
static void route(char *base, long sender, struct hil_frame *f)
{
    uint64_t bit = 1ULL << f->gseg;
    int extended = (f->flags & off[F_EXTENDED]) != 0;
    int n = 0;
    for (int i = 0; i < (int)off[L_MAX_SLOTS] && n < HIL_MAX_TARGETS; i++) {
        char *s = SLOT(base, i);
        if (U32(s, off[S_STATE]) != (uint32_t)off[V_ACTIVE] || !(U64(s, off[S_SEGMENTS]) & bit) ||
            U32(s, off[S_OVERRUN]))
            continue;
        int extra = 0;
        if (i == sender) {
            if (!U32(s, off[S_RECEIVE_OWN]))
                continue;
            extra = (int)off[F_OWN];
        }
        if (!accepts(s + off[S_FILTERS], *(int32_t *)(s + off[S_NFILTERS]), f->arb, extended))
            continue;
        int32_t nwake = *(int32_t *)(s + off[S_NWAKE]);
        if (nwake == (int32_t)off[V_ACCEPT_ALL] || accepts(s + off[S_WAKE], nwake, f->arb, extended))
            extra |= (int)off[F_WAKES];
        f->index[n] = i;
        f->extra[n] = extra;
        n++;
    }
    f->ntargets = n;
}

/* Lock held: may these frames go on the fast path? 0, -2 (fault rules armed, bus-off) or -3 (a target
 * ring has no room for them). Routes of an older generation are computed again in place. */
static int frames_ok(char *base, long sender, uint32_t generation, struct hil_frame *f, int n)
{
    if (U32(base, off[H_NRULES]) || U32(SLOT(base, sender), off[S_BUSOFF]))
        return -2;
    if (U32(base, off[H_GENERATION]) != generation)
        for (int i = 0; i < n; i++)
            route(base, sender, &f[i]);
    uint64_t records = (uint64_t)off[L_RING_RECORDS];
    for (int i = 0; i < n; i++)
        for (int k = 0; k < f[i].ntargets; k++) {
            char *s = SLOT(base, f[i].index[k]);
            if (U64(s, off[S_HEAD]) - U64(s, off[S_TAIL]) + (uint64_t)n > records)
                return -3;
        }
    return 0;
}

/* Lock held: write one frame into its targets' rings (ring.py RingPort._send_python, the same steps). */
static void write_frame(char *base, long sender, int lockstep, const struct hil_frame *f, int *wake, int *nwake)
{
    char *me = SLOT(base, sender);
    uint64_t records = (uint64_t)off[L_RING_RECORDS];
    int64_t t = lockstep ? I64(base, off[H_NOW]) + I64(base, off[H_QUANTUM]) : monotonic_ns() - I64(base, off[H_EPOCH]);
    uint64_t frames = U64(base, off[H_FRAMES]);
    U64(base, off[H_FRAMES]) = frames + 1;
    uint64_t submitted = U64(me, off[S_SUBMITTED]) + 1;
    U64(me, off[S_SUBMITTED]) = submitted;
    uint64_t seq = lockstep ? submitted : frames;
    for (int k = 0; k < f->ntargets; k++) {
        char *s = SLOT(base, f->index[k]);
        uint64_t head = U64(s, off[S_HEAD]);
        char *rec = RING(base, f->index[k]) + (head % records) * off[L_RECORD_SIZE];
        memset(rec, 0, off[L_RECORD_SIZE]);
        *(int64_t *)(rec + off[R_T]) = t;
        *(uint64_t *)(rec + off[R_SEQ]) = seq;
        *(uint32_t *)(rec + off[R_ARB]) = f->arb;
        rec[off[R_FLAGS]] = (char)(f->flags | f->extra[k]);
        rec[off[R_DLC]] = (char)f->dlc;
        rec[off[R_GSEG]] = (char)f->gseg;
        rec[off[R_SENDER]] = (char)sender;
        rec[off[R_LENGTH]] = (char)f->len;
        memcpy(rec + off[R_DATA], f->data, (size_t)f->len);
        __atomic_store_n((uint64_t *)(s + off[S_HEAD]), head + 1, __ATOMIC_RELEASE);
        U64(s, off[S_DELIVERED]) += 1;
        if (f->extra[k] & off[F_WAKES]) {
            if (lockstep) {
                int64_t due = I64(s, off[S_DUE_AT]);
                if (due < 0 || t < due)
                    I64(s, off[S_DUE_AT]) = t;
            } else if (U32(s, off[S_WAITING]) && *nwake < WAKE_MAX) {
                U32(s, off[S_WAITING]) = 0; /* one wake-up per wait: later frames find it awake */
                U32(s, off[S_FUTEX]) += 1;
                wake[(*nwake)++] = f->index[k];
            }
        }
    }
}

static int is_lockstep(char *base) { return (int)off[F_LOCKSTEP] == (int)U32(base, off[H_MODE]); }

/* send(base, tid, sender, generation, targets, gseg, arb, flags, dlc, data) -> status
 *  0 sent; 1 sent and the lock-step clock was advanced (an untimed sender while every timed client
 *  waits); -2 take the pure-Python path (routes out of date, fault rules armed, bus-off); -3 a target's
 *  ring is full (back-pressure: the Python path waits); > 0x100: errno of the lock + 0x100. */
static PyObject *native_send(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    char *base;
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "send() takes 10 arguments");
        return NULL;
    }
    if (parse_base(args[0], &base) < 0)
        return NULL;
    uint32_t tid = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    long sender = PyLong_AsLong(args[2]);
    uint32_t generation = (uint32_t)PyLong_AsUnsignedLong(args[3]);
    if (PyErr_Occurred())
        return NULL;
    struct frame f;
    if (parse_frame(args[4], args[5], args[6], args[7], args[8], args[9], &f) < 0)
        return NULL;
    uint32_t *word = (uint32_t *)(base + off[H_LOCK]);
    int err = bus_lock(word, tid);
    if (err) {
        PyBuffer_Release(&f.data);
        return PyLong_FromLong(0x100 + err);
    }
    int wake[WAKE_MAX], nwake = 0;
    uint32_t masks[2] = {0, 0};
    int lockstep = is_lockstep(base);
    long status = frames_ok(base, sender, generation, &f.f, 1);
    if (status == 0) {
        write_frame(base, sender, lockstep, &f.f, wake, &nwake);
        if (lockstep && U32(base, off[H_RUNNING]) == 0) {
            nwake = advance(base, wake, nwake, masks);
            status = 1;
        }
    }
    bus_unlock(word, tid);
    PyBuffer_Release(&f.data);
    wake_slots(base, wake, nwake, -1, masks);
    return PyLong_FromLong(status);
}

/* pull(base, index) -> list of records (t, seq, arb, flags, dlc, gseg, sender, length, data) from the
 * slot's ring, oldest first; the ring's tail moves past them. ring.py RingPort._pull's read. */
static PyObject *native_pull(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    char *base;
    if (nargs != 2 || parse_base(args[0], &base) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "pull(base, index)");
        return NULL;
    }
    long index = PyLong_AsLong(args[1]);
    if (PyErr_Occurred())
        return NULL;
    char *s = SLOT(base, index);
    uint64_t records = (uint64_t)off[L_RING_RECORDS];
    uint64_t head = __atomic_load_n((uint64_t *)(s + off[S_HEAD]), __ATOMIC_ACQUIRE);
    uint64_t tail = U64(s, off[S_TAIL]);
    PyObject *out = PyList_New((Py_ssize_t)(head - tail));
    if (out == NULL)
        return NULL;
    for (uint64_t i = tail; i < head; i++) {
        char *rec = RING(base, index) + (i % records) * off[L_RECORD_SIZE];
        int length = (unsigned char)rec[off[R_LENGTH]];
        if (length > off[R_DATA_SIZE])
            length = (int)off[R_DATA_SIZE];
        PyObject *item = Py_BuildValue("(LKkiiiiiy#)", (long long)*(int64_t *)(rec + off[R_T]),
                                       (unsigned long long)*(uint64_t *)(rec + off[R_SEQ]),
                                       (unsigned long)*(uint32_t *)(rec + off[R_ARB]),
                                       (int)(unsigned char)rec[off[R_FLAGS]], (int)(unsigned char)rec[off[R_DLC]],
                                       (int)(unsigned char)rec[off[R_GSEG]], (int)(unsigned char)rec[off[R_SENDER]],
                                       length, rec + off[R_DATA], (Py_ssize_t)length);
        if (item == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, (Py_ssize_t)(i - tail), item);
    }
    U64(s, off[S_TAIL]) = head;
    return out;
}

/* The lock-step block (struct hil_native_api's block, hil/_native_api.h): write the frames of this
 * instant, mark the slot blocked until wake_at, a waking frame or pending, run the clock if this was the
 * last timed client running, and wake who became due. */
static int hil_block(char *base, uint32_t tid, long index, int64_t wake_at, int64_t pending, uint32_t generation,
                     struct hil_frame *f, int n, uint32_t *blocked, uint32_t *expected, uint32_t *clock_word)
{
    uint32_t *word = (uint32_t *)(base + off[H_LOCK]);
    int err = bus_lock(word, tid);
    if (err)
        return err;
    int wake[WAKE_MAX], nwake = 0;
    uint32_t masks[2] = {0, 0};
    int ok = n ? frames_ok(base, index, generation, f, n) : 0;
    if (ok) {
        bus_unlock(word, tid);
        return ok;
    }
    for (int i = 0; i < n; i++)
        write_frame(base, index, 1, &f[i], wake, &nwake);
    char *s = SLOT(base, index);
    U32(s, off[S_BLOCKED]) = 1;
    I64(s, off[S_WAKE_AT]) = wake_at;
    int64_t due = I64(s, off[S_DUE_AT]);
    if (pending >= 0 && (due < 0 || pending < due))
        I64(s, off[S_DUE_AT]) = pending;
    U32(base, off[H_RUNNING]) -= 1;
    if (U32(base, off[H_RUNNING]) == 0)
        nwake = advance(base, wake, nwake, masks);
    *blocked = U32(s, off[S_BLOCKED]);
    *expected = U32(s, off[S_FUTEX]);
    *clock_word = U32(base, off[H_CLOCK_WORDS] + 4 * (index / 32));
    bus_unlock(word, tid);
    wake_slots(base, wake, nwake, (int)index, masks);
    return 0;
}

/* block(base, tid, index, wake_at, pending_due, generation, frames) -> (still blocked, futex value to
 * wait on, clock word), or an int: -2/-3 (the frames could not take the fast path: nothing written, not
 * blocked) or an errno. A timed client writes the frames it sent at this instant (a list of (targets, gseg,
 * arb, flags, dlc, data): nobody can see them before the clock moves, and it cannot move before this call)
 * and waits in lock-step time: ring.py RingPort.wait_lockstep(). */
static PyObject *native_block(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    char *base;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "block() takes 7 arguments");
        return NULL;
    }
    if (parse_base(args[0], &base) < 0)
        return NULL;
    uint32_t tid = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    long index = PyLong_AsLong(args[2]);
    int64_t wake_at = PyLong_AsLongLong(args[3]);
    int64_t pending = PyLong_AsLongLong(args[4]);
    uint32_t generation = (uint32_t)PyLong_AsUnsignedLong(args[5]);
    if (PyErr_Occurred())
        return NULL;
    struct frame f[OUTBOX];
    struct hil_frame frames[OUTBOX];
    int n = parse_outbox(args[6], f, frames);
    if (n < 0)
        return NULL;
    uint32_t blocked = 0, expected = 0, clock_word = 0;
    int status = hil_block(base, tid, index, wake_at, pending, generation, frames, n, &blocked, &expected,
                           &clock_word);
    for (int i = 0; i < n; i++)
        PyBuffer_Release(&f[i].data);
    if (status)
        return PyLong_FromLong(status);
    return Py_BuildValue("(kkk)", (unsigned long)blocked, (unsigned long)expected, (unsigned long)clock_word);
}

/* ---- the C API (hil/_native_api.h) --------------------------------------------------------------- */

static int hil_sleep_on_clock(char *base, long index, uint32_t expected, uint32_t word, PyObject *alive)
{
    char *s = SLOT(base, index);
    uint32_t bit = 1u << (index % 32);
    uint32_t *clock = (uint32_t *)(base + off[H_CLOCK_WORDS] + 4 * (index / 32));
    while (U32(s, off[S_FUTEX]) == expected) {
        struct timespec ts;
        clock_gettime(CLOCK_MONOTONIC, &ts); /* FUTEX_WAIT_BITSET takes an absolute time */
        ts.tv_nsec += 500000000L;
        if (ts.tv_nsec >= 1000000000L) {
            ts.tv_sec += 1;
            ts.tv_nsec -= 1000000000L;
        }
        Py_BEGIN_ALLOW_THREADS
        syscall(SYS_futex, clock, FUTEX_WAIT_BITSET, word, &ts, NULL, bit);
        Py_END_ALLOW_THREADS
        if (PyErr_CheckSignals() < 0) /* a signal's handler raised (NodeStop): as the Python wait would */
            return -1;
        if (U32(s, off[S_FUTEX]) != expected)
            return 0;
        uint32_t now_word = U32(base, off[H_CLOCK_WORDS] + 4 * (index / 32));
        if (now_word == word && alive != NULL) { /* half a second without a move of the clock */
            PyObject *r = PyObject_CallNoArgs(alive);
            if (r == NULL)
                return -1;
            Py_DECREF(r);
        }
        word = now_word;
    }
    return 0;
}

static uint64_t hil_pending(char *base, long index)
{
    char *s = SLOT(base, index);
    if (U32(s, off[S_OVERRUN]))
        return UINT64_MAX; /* overrun: RingPort.take reports it */
    return __atomic_load_n((uint64_t *)(s + off[S_HEAD]), __ATOMIC_ACQUIRE) - U64(s, off[S_TAIL]);
}

static void hil_peek(char *base, long index, uint64_t k, struct hil_record *out)
{
    char *s = SLOT(base, index);
    char *rec = RING(base, index) + ((U64(s, off[S_TAIL]) + k) % (uint64_t)off[L_RING_RECORDS]) * off[L_RECORD_SIZE];
    out->t = *(int64_t *)(rec + off[R_T]);
    out->seq = *(uint64_t *)(rec + off[R_SEQ]);
    out->arb = *(uint32_t *)(rec + off[R_ARB]);
    out->flags = (unsigned char)rec[off[R_FLAGS]];
    out->dlc = (unsigned char)rec[off[R_DLC]];
    out->gseg = (unsigned char)rec[off[R_GSEG]];
    out->sender = (unsigned char)rec[off[R_SENDER]];
    out->length = (unsigned char)rec[off[R_LENGTH]];
    if (out->length > off[R_DATA_SIZE] || out->length > (int)sizeof out->data)
        out->length = (int)(off[R_DATA_SIZE] < (long)sizeof out->data ? off[R_DATA_SIZE] : (long)sizeof out->data);
    memcpy(out->data, rec + off[R_DATA], (size_t)out->length);
}

static void hil_take(char *base, long index, uint64_t n)
{
    char *s = SLOT(base, index);
    U64(s, off[S_TAIL]) = U64(s, off[S_TAIL]) + n;
}

/* The paced wait (struct hil_native_api's wait_wall): the frames written as RingPort.send writes a paced
 * client's, then RingPort.wait_wall's sleep on the slot's futex, to an absolute deadline. */
static int hil_wait_wall(char *base, uint32_t tid, long index, int64_t wake_at, uint32_t generation,
                         struct hil_frame *f, int n, PyObject *alive, int64_t *now)
{
    uint32_t *word = (uint32_t *)(base + off[H_LOCK]);
    int err = bus_lock(word, tid);
    if (err)
        return err;
    int wake[WAKE_MAX], nwake = 0;
    int ok = n ? frames_ok(base, index, generation, f, n) : 0;
    if (ok) {
        bus_unlock(word, tid);
        return ok;
    }
    for (int i = 0; i < n; i++)
        write_frame(base, index, 0, &f[i], wake, &nwake);
    char *s = SLOT(base, index);
    int64_t epoch = I64(base, off[H_EPOCH]);
    int sleep = U64(s, off[S_HEAD]) == U64(s, off[S_TAIL]) && !U32(s, off[S_OVERRUN]) &&
                monotonic_ns() - epoch < wake_at;
    uint32_t expected = 0;
    if (sleep) {
        U32(s, off[S_WAITING]) = 1;
        expected = U32(s, off[S_FUTEX]);
    }
    bus_unlock(word, tid);
    wake_slots(base, wake, nwake, (int)index, NULL);
    uint32_t *futex = (uint32_t *)(s + off[S_FUTEX]);
    while (sleep && U32(s, off[S_FUTEX]) == expected) {
        int64_t t = monotonic_ns();
        if (t - epoch >= wake_at)
            break;
        int64_t until = epoch + wake_at, watch = t + 500000000LL; /* alive() every half second */
        int watching = watch < until;
        if (watching)
            until = watch;
        struct timespec ts = {(time_t)(until / 1000000000LL), (long)(until % 1000000000LL)};
        Py_BEGIN_ALLOW_THREADS
        syscall(SYS_futex, futex, FUTEX_WAIT_BITSET, expected, &ts, NULL, FUTEX_BITSET_MATCH_ANY);
        Py_END_ALLOW_THREADS
        if (PyErr_CheckSignals() < 0) { /* a signal's handler raised (NodeStop): as the Python wait would */
            U32(s, off[S_WAITING]) = 0;
            return -1;
        }
        if (watching && U32(s, off[S_FUTEX]) == expected && monotonic_ns() >= watch && alive != NULL) {
            PyObject *r = PyObject_CallNoArgs(alive);
            if (r == NULL) {
                U32(s, off[S_WAITING]) = 0;
                return -1;
            }
            Py_DECREF(r);
        }
    }
    U32(s, off[S_WAITING]) = 0;
    *now = monotonic_ns() - epoch;
    return 0;
}

static int hil_lockstep(char *base) { return is_lockstep(base); }
/* the bus clock: the header's now in lock-step, the wall from the bus's epoch when paced (RingPort.now_ns) */
static int64_t hil_now_ns(char *base)
{
    return is_lockstep(base) ? I64(base, off[H_NOW]) : monotonic_ns() - I64(base, off[H_EPOCH]);
}
static uint32_t hil_generation(char *base) { return U32(base, off[H_GENERATION]); }
static int64_t hil_quantum_ns(char *base) { return I64(base, off[H_QUANTUM]); }

static const struct hil_native_api api = {HIL_NATIVE_API_VERSION, hil_block,  hil_sleep_on_clock, hil_pending,
                                          hil_peek,               hil_take,   hil_now_ns,         hil_generation,
                                          hil_quantum_ns,         hil_parse_targets, hil_lockstep,
                                          hil_wait_wall};

/* sleep_until(base, tid, index, wake_at, generation, frames, alive) -> the bus time (ns) once the clock made
 * this client due, or -2/-3 as block() (nothing written, not blocked): block() and RingPort._sleep_on_clock
 * in one call, for a timed client with nothing to take (RingPort.sleep_until). */
static PyObject *native_sleep_until(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    char *base;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "sleep_until() takes 7 arguments");
        return NULL;
    }
    if (parse_base(args[0], &base) < 0)
        return NULL;
    uint32_t tid = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    long index = PyLong_AsLong(args[2]);
    int64_t wake_at = PyLong_AsLongLong(args[3]);
    uint32_t generation = (uint32_t)PyLong_AsUnsignedLong(args[4]);
    PyObject *alive = args[6];
    if (PyErr_Occurred())
        return NULL;
    struct frame f[OUTBOX];
    struct hil_frame frames[OUTBOX];
    int n = parse_outbox(args[5], f, frames);
    if (n < 0)
        return NULL;
    uint32_t blocked = 0, expected = 0, clock_word = 0;
    int status = hil_block(base, tid, index, wake_at, -1, generation, frames, n, &blocked, &expected, &clock_word);
    for (int i = 0; i < n; i++)
        PyBuffer_Release(&f[i].data);
    if (status < 0)
        return PyLong_FromLong(status);
    if (status > 0) {
        errno = status;
        return PyErr_SetFromErrno(PyExc_OSError);
    }
    if (blocked && hil_sleep_on_clock(base, index, expected, clock_word, alive) < 0)
        return NULL;
    return PyLong_FromLongLong(I64(base, off[H_NOW]));
}

/* The SYNC producer's frame (targets, gseg, arb, flags, dlc, data) into *tick, its data copied to ``data`` (64
 * bytes: the counter's byte is written there) and the buffer released. 0, or -1 with an exception set. */
static int parse_tick(PyObject *t, long counter, struct frame *tick, unsigned char *data)
{
    if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != 6 ||
        parse_frame(PyTuple_GET_ITEM(t, 0), PyTuple_GET_ITEM(t, 1), PyTuple_GET_ITEM(t, 2), PyTuple_GET_ITEM(t, 3),
                    PyTuple_GET_ITEM(t, 4), PyTuple_GET_ITEM(t, 5), tick) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "the frame is (targets, gseg, arb, flags, dlc, data)");
        return -1;
    }
    memcpy(data, tick->f.data, (size_t)tick->f.len);
    PyBuffer_Release(&tick->data);
    tick->f.data = data;
    if (counter > 0 && tick->f.len < 1) {
        PyErr_SetString(PyExc_ValueError, "a counting frame has a first byte");
        return -1;
    }
    return 0;
}

/* The grid both SYNC loops take, their first eleven arguments: (base, tid, index, generation, frame, first_ns,
 * period_ns, count, until_s, counter, value). 0, or -1 with an exception set. */
struct grid {
    char *base;
    uint32_t tid, generation;
    long index, count, counter, value;
    int64_t first, period;
    double until;
    struct frame tick;
    unsigned char data[64];
};

static int parse_grid(PyObject *const *args, struct grid *g)
{
    if (parse_base(args[0], &g->base) < 0)
        return -1;
    g->tid = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    g->index = PyLong_AsLong(args[2]);
    g->generation = (uint32_t)PyLong_AsUnsignedLong(args[3]);
    g->first = PyLong_AsLongLong(args[5]), g->period = PyLong_AsLongLong(args[6]);
    g->count = PyLong_AsLong(args[7]);
    g->until = args[8] == Py_None ? INFINITY : PyFloat_AsDouble(args[8]);
    g->counter = PyLong_AsLong(args[9]), g->value = PyLong_AsLong(args[10]);
    if (PyErr_Occurred())
        return -1;
    if (g->period <= 0) {
        PyErr_SetString(PyExc_ValueError, "the period must be positive");
        return -1;
    }
    return parse_tick(args[4], g->counter, &g->tick, g->data);
}

/* ticks(base, tid, index, generation, frame, first_ns, period_ns, count, until_s, counter, value, outbox, alive,
 * now_ns) -> (ticks, wrote_outbox, pending, slept, value, rows): the SYNC producer's lock-step loop
 * (hil/sync_producer.py) for ``count`` instants first_ns + i period_ns up to bus time until_s: at each, what
 * HilBus.sleep_until(deadline) does (the sleep in lock-step time, the frames of the instant before written
 * with it), then the send of ``frame`` (targets, gseg, arb, flags, dlc, data), which goes with the next wait
 * as a Python send's does. The frames of ``outbox`` go with the first wait. ``counter`` > 0: the frame's
 * first byte counts 1..counter (``value``: the last one sent). It stops where the Python path goes on: a
 * frame waiting in the ring before a sleep, or after it (``slept``: that instant's sleep is done, its send is
 * not), a deadline not ahead, a wait that cannot take the fast path. ``pending``: the last frame sent is not
 * written yet (the caller queues it). rows: (bus ns, woke, done) of each instant, woke and done in
 * monotonic seconds. */
static PyObject *native_ticks(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    struct grid g;
    if (nargs != 14) {
        PyErr_SetString(PyExc_TypeError, "ticks() takes 14 arguments");
        return NULL;
    }
    if (parse_grid(args, &g) < 0)
        return NULL;
    PyObject *alive = args[12];
    int64_t now = PyLong_AsLongLong(args[13]);
    if (PyErr_Occurred())
        return NULL;
    struct frame f[OUTBOX];
    struct hil_frame frames[OUTBOX];
    int n = parse_outbox(args[11], f, frames);
    if (n < 0)
        return NULL;
    PyObject *rows = PyList_New(0);
    long done = 0;
    int wrote = 0, pending = 0, slept = 0;
    char *s = SLOT(g.base, g.index);
    while (rows != NULL && done < g.count) {
        /* SyncProducer.run: deadline = k T / 1e9, then HilBus.sleep_until(deadline) */
        double deadline = (double)(g.first + done * g.period) / 1e9;
        if (deadline > g.until)
            break;
        double timeout = deadline - (double)now / 1e9;
        if (!(timeout > 0.0))
            break;
        if (U64(s, off[S_HEAD]) != U64(s, off[S_TAIL]) || U32(s, off[S_OVERRUN])) /* RingPort.sleep_until's test */
            break;
        double ns = nearbyint(timeout * 1e9);
        int64_t wake_at = now + (ns > 1.0 ? (int64_t)ns : 1);
        uint32_t blocked = 0, expected = 0, clock_word = 0;
        int status = wrote || !n ? hil_block(g.base, g.tid, g.index, wake_at, -1, g.generation, &g.tick.f, pending,
                                             &blocked, &expected, &clock_word)
                                 : hil_block(g.base, g.tid, g.index, wake_at, -1, g.generation, frames, n, &blocked,
                                             &expected, &clock_word);
        if (status < 0)
            break;
        if (status > 0) {
            errno = status;
            PyErr_SetFromErrno(PyExc_OSError);
            Py_CLEAR(rows);
            break;
        }
        wrote = 1;
        pending = 0;
        if (blocked && hil_sleep_on_clock(g.base, g.index, expected, clock_word, alive) < 0) {
            Py_CLEAR(rows);
            break;
        }
        now = I64(g.base, off[H_NOW]);
        if (U64(s, off[S_HEAD]) != U64(s, off[S_TAIL]) || U32(s, off[S_OVERRUN])) { /* not idle: frames came */
            slept = 1;
            break;
        }
        double woke = (double)monotonic_ns() / 1e9;
        if (g.counter > 0) {
            g.value = g.value % g.counter + 1;
            g.data[0] = (unsigned char)g.value;
        }
        pending = 1;
        done++;
        PyObject *row = Py_BuildValue("(LLdd)", (long long)(g.first + (done - 1) * g.period), (long long)now, woke,
                                      (double)monotonic_ns() / 1e9);
        if (row == NULL || PyList_Append(rows, row) < 0) {
            Py_XDECREF(row);
            Py_CLEAR(rows);
            break;
        }
        Py_DECREF(row);
    }
    for (int i = 0; i < n; i++)
        PyBuffer_Release(&f[i].data);
    if (rows == NULL)
        return NULL;
    return Py_BuildValue("(lOOOlN)", done, wrote ? Py_True : Py_False, pending ? Py_True : Py_False,
                         slept ? Py_True : Py_False, g.value, rows);
}

/* ticks_wall(base, tid, index, generation, frame, first_ns, period_ns, count, until_s, counter, value) -> (value,
 * rows): the SYNC producer's paced loop (hil/sync_producer.py) in one call: for up to ``count`` instants first_ns
 * + k period_ns of the bus clock (on CLOCK_MONOTONIC from the bus's epoch) up to bus time until_s, an absolute
 * clock_nanosleep to the instant, then ``frame`` (targets, gseg, arb, flags, dlc, data) written at once. An
 * instant that passed entirely while the producer was not running is skipped, never sent late in a burst.
 * ``counter`` > 0: the frame's first byte counts 1..counter (``value``: the last one sent). It stops where the
 * Python path goes on: a frame in its ring (another producer's SYNC), a frame that cannot take the fast path
 * (fault rules, bus-off, a full ring: that instant's sleep is done, its send is not). rows: (instant ns, bus ns
 * at the wake-up, woke, done) per frame sent, woke and done in monotonic seconds. */
static PyObject *native_ticks_wall(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    struct grid g;
    if (nargs != 11) {
        PyErr_SetString(PyExc_TypeError, "ticks_wall() takes 11 arguments");
        return NULL;
    }
    if (parse_grid(args, &g) < 0)
        return NULL;
    PyObject *rows = PyList_New(0);
    char *s = SLOT(g.base, g.index);
    int64_t epoch = I64(g.base, off[H_EPOCH]), instant = g.first;
    uint32_t *word = (uint32_t *)(g.base + off[H_LOCK]);
    for (long done = 0; rows != NULL && done < g.count; done++) {
        if ((double)instant / 1e9 > g.until)
            break;
        if (U64(s, off[S_HEAD]) != U64(s, off[S_TAIL]) || U32(s, off[S_OVERRUN]))
            break;
        int64_t at = epoch + instant;
        struct timespec ts = {(time_t)(at / 1000000000LL), (long)(at % 1000000000LL)};
        int rc;
        Py_BEGIN_ALLOW_THREADS
        rc = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL);
        Py_END_ALLOW_THREADS
        if (rc == EINTR && PyErr_CheckSignals() < 0) { /* a signal's handler raised (NodeStop) */
            Py_CLEAR(rows);
            break;
        }
        if (rc == EINTR) { /* the handler ran: sleep on to the same instant */
            done--;
            continue;
        }
        int64_t woke_ns = monotonic_ns();
        if (U64(s, off[S_HEAD]) != U64(s, off[S_TAIL]) || U32(s, off[S_OVERRUN]))
            break;
        if (g.counter > 0)
            g.data[0] = (unsigned char)(g.value % g.counter + 1);
        int err = bus_lock(word, g.tid);
        if (err) {
            errno = err;
            PyErr_SetFromErrno(PyExc_OSError);
            Py_CLEAR(rows);
            break;
        }
        /* behind by whole periods (read under the lock, just before the frame's stamp): those instants passed
         * entirely while the producer was not running, and are skipped */
        int64_t behind = monotonic_ns() - (epoch + instant);
        if (behind >= g.period) {
            bus_unlock(word, g.tid);
            instant += behind / g.period * g.period;
            done--; /* this instant is not sent yet */
            continue;
        }
        int wake[WAKE_MAX], nwake = 0;
        int ok = frames_ok(g.base, g.index, g.generation, &g.tick.f, 1);
        if (ok == 0)
            write_frame(g.base, g.index, 0, &g.tick.f, wake, &nwake);
        bus_unlock(word, g.tid);
        if (ok != 0)
            break;
        wake_slots(g.base, wake, nwake, (int)g.index, NULL);
        if (g.counter > 0)
            g.value = g.value % g.counter + 1;
        PyObject *row = Py_BuildValue("(LLdd)", (long long)instant, (long long)(woke_ns - epoch),
                                      (double)woke_ns / 1e9, (double)monotonic_ns() / 1e9);
        if (row == NULL || PyList_Append(rows, row) < 0) {
            Py_XDECREF(row);
            Py_CLEAR(rows);
            break;
        }
        Py_DECREF(row);
        instant += g.period;
    }
    if (rows == NULL)
        return NULL;
    return Py_BuildValue("(lN)", g.value, rows);
}

/* route(base, sender, gseg, arb, flags) -> ((slot index, extra flags), ...): the targets the fast path
 * computes for a frame when its routes are out of date (SharedBus.route's; the caller holds the lock) */
static PyObject *native_route(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    char *base;
    if (nargs != 5 || parse_base(args[0], &base) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "route(base, sender, gseg, arb, flags)");
        return NULL;
    }
    struct hil_frame f;
    memset(&f, 0, sizeof f);
    long sender = PyLong_AsLong(args[1]);
    f.gseg = PyLong_AsLong(args[2]);
    f.arb = (uint32_t)PyLong_AsUnsignedLong(args[3]);
    f.flags = PyLong_AsLong(args[4]);
    if (PyErr_Occurred())
        return NULL;
    if (f.gseg < 0 || f.gseg > 63) {
        PyErr_SetString(PyExc_ValueError, "route(): a global segment is 0..63");
        return NULL;
    }
    route(base, sender, &f);
    PyObject *out = PyTuple_New(f.ntargets);
    for (int k = 0; out != NULL && k < f.ntargets; k++) {
        PyObject *t = Py_BuildValue("(ii)", f.index[k], f.extra[k]);
        if (t == NULL) {
            Py_CLEAR(out);
            break;
        }
        PyTuple_SET_ITEM(out, k, t);
    }
    return out;
}

/* advance(base, tid) -> 0 or errno: take the lock, run the lock-step clock, wake who is due. */
static PyObject *native_advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    char *base;
    if (nargs != 2 || parse_base(args[0], &base) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "advance(base, tid)");
        return NULL;
    }
    uint32_t tid = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    uint32_t *word = (uint32_t *)(base + off[H_LOCK]);
    int err = bus_lock(word, tid);
    if (err)
        return PyLong_FromLong(err);
    int wake[WAKE_MAX];
    uint32_t masks[2] = {0, 0};
    int nwake = advance(base, wake, 0, masks);
    bus_unlock(word, tid);
    wake_slots(base, wake, nwake, -1, masks);
    return PyLong_FromLong(0);
}

/* prepare_sleep(base, tid, index, pending_due, lockstep) -> futex value to wait on, or -1 if frames came
 * in meanwhile (do not sleep). ring.py RingPort.wait_wall(). */
static PyObject *native_prepare_sleep(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    char *base;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "prepare_sleep() takes 5 arguments");
        return NULL;
    }
    if (parse_base(args[0], &base) < 0)
        return NULL;
    uint32_t tid = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    long index = PyLong_AsLong(args[2]);
    int64_t pending = PyLong_AsLongLong(args[3]);
    long lockstep = PyLong_AsLong(args[4]);
    if (PyErr_Occurred())
        return NULL;
    uint32_t *word = (uint32_t *)(base + off[H_LOCK]);
    int err = bus_lock(word, tid);
    if (err)
        return PyLong_FromLong(-1);
    char *s = SLOT(base, index);
    long result;
    if (U64(s, off[S_HEAD]) != U64(s, off[S_TAIL])) {
        result = -1;
    } else {
        if (lockstep) {
            int64_t due = I64(s, off[S_DUE_AT]);
            if (pending >= 0 && (due < 0 || pending < due))
                I64(s, off[S_DUE_AT]) = pending;
        }
        U32(s, off[S_WAITING]) = 1;
        result = (long)U32(s, off[S_FUTEX]);
    }
    bus_unlock(word, tid);
    return PyLong_FromLong(result);
}

static PyObject *native_stats(PyObject *self, PyObject *unused)
{
    return Py_BuildValue("{sKsKsKsK}", "lock_fast", lock_fast, "lock_spun", lock_spun, "lock_slept", lock_slept,
                         "wake_calls", wakes_sent);
}

static PyMethodDef methods[] = {
    {"stats", (PyCFunction)native_stats, METH_NOARGS, "counts of this process: locks taken at once, after "
     "spinning, after sleeping in the kernel; futex wake calls made (one per instant for all timed clients due then)"},
    {"lock", (PyCFunction)(void (*)(void))native_lock, METH_FASTCALL, "lock(address, tid) -> 0 or errno"},
    {"unlock", (PyCFunction)(void (*)(void))native_unlock, METH_FASTCALL, "unlock(address, tid) -> 0 or errno"},
    {"wait", (PyCFunction)(void (*)(void))native_wait, METH_FASTCALL,
     "wait(address, expected, timeout[, bits]) -> 0 or errno"},
    {"wake", (PyCFunction)(void (*)(void))native_wake, METH_FASTCALL, "wake(address, count[, bits]) -> 0 or errno"},
    {"configure", (PyCFunction)native_configure, METH_O, "configure(offsets): the bus layout"},
    {"send", (PyCFunction)(void (*)(void))native_send, METH_FASTCALL, "send a frame into its target rings"},
    {"block", (PyCFunction)(void (*)(void))native_block, METH_FASTCALL,
     "a timed client writes its frames of this instant and waits (lock-step)"},
    {"pull", (PyCFunction)(void (*)(void))native_pull, METH_FASTCALL, "the records waiting in a slot's ring"},
    {"configure_messages", (PyCFunction)(void (*)(void))native_configure_messages, METH_FASTCALL,
     "configure_messages(cls, flag bits, slot names): the can.Message that message() builds"},
    {"message", (PyCFunction)(void (*)(void))native_message, METH_FASTCALL,
     "message(time_ns, arb, flags, dlc, data, channel) -> can.Message"},
    {"record_message", (PyCFunction)(void (*)(void))native_record_message, METH_FASTCALL,
     "record_message(channels, record) -> can.Message"},
    {"order_key", (PyCFunction)(void (*)(void))native_order_key, METH_FASTCALL,
     "order_key(parts, record) -> the lock-step order's sort key"},
    {"advance", (PyCFunction)(void (*)(void))native_advance, METH_FASTCALL, "run the lock-step clock"},
    {"route", (PyCFunction)(void (*)(void))native_route, METH_FASTCALL,
     "route(base, sender, gseg, arb, flags) -> the targets the fast path computes (lock held)"},
    {"ticks", (PyCFunction)(void (*)(void))native_ticks, METH_FASTCALL,
     "a timed client's grid of sends: sleep until each instant, send the frame there (the SYNC producer's)"},
    {"ticks_wall", (PyCFunction)(void (*)(void))native_ticks_wall, METH_FASTCALL,
     "the SYNC producer's paced loop: sleep to each instant of a grid, send the frame"},
    {"sleep_until", (PyCFunction)(void (*)(void))native_sleep_until, METH_FASTCALL,
     "a timed client with nothing to take writes its frames and waits (block and the clock's sleep)"},
    {"prepare_sleep", (PyCFunction)(void (*)(void))native_prepare_sleep, METH_FASTCALL,
     "register a wait on the wall clock"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "hil._native", "futex primitives for hil.futex", -1,
                                    methods};

PyMODINIT_FUNC PyInit__native(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    PyObject *capsule = PyCapsule_New((void *)&api, HIL_NATIVE_API_CAPSULE, NULL);
    if (capsule == NULL || PyModule_AddObject(m, "_api", capsule) < 0) {
        Py_XDECREF(capsule);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
