/* The accelerator of hil.futex: the same futex protocol as its ctypes path, without ctypes.
 *
 * lock/unlock speak the kernel's PI-futex protocol (the word holds the owner's thread id), so a
 * process using this module and one using the ctypes path share a lock: an uncontended lock or
 * unlock is one compare-and-swap here, and the kernel's FUTEX_LOCK_PI / FUTEX_UNLOCK_PI otherwise.
 * Every call returns 0 or an errno; hil/futex.py turns errors into exceptions and retries.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <errno.h>
#include <linux/futex.h>
#include <stdint.h>
#include <string.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

static long sys_futex(uint32_t *addr, int op, uint32_t val, const struct timespec *ts)
{
    return syscall(SYS_futex, addr, op, val, ts, NULL, 0);
}

static int parse_addr(PyObject *obj, uint32_t **addr)
{
    unsigned long long a = PyLong_AsUnsignedLongLong(obj);
    if (a == (unsigned long long)-1 && PyErr_Occurred())
        return -1;
    *addr = (uint32_t *)(uintptr_t)a;
    return 0;
}

static PyObject *native_lock(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    uint32_t *addr;
    if (nargs != 2 || parse_addr(args[0], &addr) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "lock(address, tid)");
        return NULL;
    }
    uint32_t tid = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    if (PyErr_Occurred())
        return NULL;
    uint32_t expected = 0;
    if (__atomic_compare_exchange_n(addr, &expected, tid, 0, __ATOMIC_ACQUIRE, __ATOMIC_RELAXED))
        return PyLong_FromLong(0);
    long r;
    int err = 0;
    Py_BEGIN_ALLOW_THREADS
    r = sys_futex(addr, FUTEX_LOCK_PI, 0, NULL);
    if (r == -1)
        err = errno;
    Py_END_ALLOW_THREADS
    return PyLong_FromLong(err);
}

static PyObject *native_unlock(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    uint32_t *addr;
    if (nargs != 2 || parse_addr(args[0], &addr) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "unlock(address, tid)");
        return NULL;
    }
    uint32_t tid = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    if (PyErr_Occurred())
        return NULL;
    uint32_t expected = tid;
    if (__atomic_compare_exchange_n(addr, &expected, 0, 0, __ATOMIC_RELEASE, __ATOMIC_RELAXED))
        return PyLong_FromLong(0);
    long r = sys_futex(addr, FUTEX_UNLOCK_PI, 0, NULL); /* waiters queued: the kernel hands it over */
    return PyLong_FromLong(r == -1 ? errno : 0);
}

static PyObject *native_wait(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    uint32_t *addr;
    if (nargs != 3 || parse_addr(args[0], &addr) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "wait(address, expected, timeout)");
        return NULL;
    }
    uint32_t expected = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    double timeout = PyFloat_AsDouble(args[2]);
    if (PyErr_Occurred())
        return NULL;
    struct timespec ts;
    ts.tv_sec = (time_t)timeout;
    ts.tv_nsec = (long)((timeout - (double)ts.tv_sec) * 1e9);
    long r;
    int err = 0;
    Py_BEGIN_ALLOW_THREADS
    r = sys_futex(addr, FUTEX_WAIT, expected, &ts);
    if (r == -1)
        err = errno;
    Py_END_ALLOW_THREADS
    if (err == EAGAIN || err == ETIMEDOUT || err == EINTR)
        err = 0;
    return PyLong_FromLong(err);
}

static PyObject *native_wake(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    uint32_t *addr;
    if (nargs != 2 || parse_addr(args[0], &addr) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "wake(address, count)");
        return NULL;
    }
    int count = (int)PyLong_AsLong(args[1]);
    if (PyErr_Occurred())
        return NULL;
    long r = sys_futex(addr, FUTEX_WAKE, (uint32_t)count, NULL);
    return PyLong_FromLong(r == -1 ? errno : 0);
}


/* ---- the bus rings (hil/bus/ring.py): the same operations as its pure-Python path ----------------
 * The layout is not restated here: hil/bus/ring.py passes every offset from its declaration
 * (hil/bus/shm.py) to configure() before the first call. */
enum { H_LOCK, H_RUNNING, H_GENERATION, H_NOW, H_QUANTUM, H_EPOCH, H_FRAMES, H_NRULES, H_HOLD, H_MODE,
       S_STATE, S_TIMED, S_BLOCKED, S_WAITING, S_FUTEX, S_OVERRUN, S_BUSOFF, S_WAKE_AT, S_DUE_AT, S_SUBMITTED,
       S_DELIVERED, S_HEAD, S_TAIL,
       L_SLOTS, L_SLOT_SIZE, L_MAX_SLOTS, L_RINGS, L_RING_BYTES, L_RING_RECORDS, L_RECORD_SIZE,
       R_T, R_SEQ, R_ARB, R_FLAGS, R_DLC, R_GSEG, R_SENDER, R_LENGTH, R_DATA, R_DATA_SIZE,
       F_WAKES, F_LOCKSTEP, N_OFFSETS };
static long off[N_OFFSETS];
static int configured = 0;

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
    configured = 1;
    Py_RETURN_NONE;
}

/* Take the PI lock: a few hundred tries while the owner is likely running on another core, then the
 * kernel (which boosts the owner if we are real-time). Returns 0 or an errno. */
static int bus_lock(uint32_t *word, uint32_t tid)
{
    for (int spin = 0; spin < 100; spin++) { /* ~5 us: the owner holds it for about one */
        uint32_t expected = 0;
        if (__atomic_compare_exchange_n(word, &expected, tid, 0, __ATOMIC_ACQUIRE, __ATOMIC_RELAXED))
            return 0;
#if defined(__x86_64__) || defined(__i386__)
        __builtin_ia32_pause();
#endif
    }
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
static int advance(char *base, int *wake, int nwake)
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
                    wake[nwake++] = i;
                }
            } else if (is_due) {
                I64(s, off[S_DUE_AT]) = -1;
                if (U32(s, off[S_WAITING])) {
                    U32(s, off[S_WAITING]) = 0;
                    U32(s, off[S_FUTEX]) += 1;
                    wake[nwake++] = i;
                }
            }
        }
    }
    return nwake;
}

static void wake_slots(char *base, const int *wake, int nwake, int except)
{
    for (int k = 0; k < nwake; k++)
        if (wake[k] != except)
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

/* send(base, tid, sender, generation, targets, gseg, arb, flags, dlc, data) -> status
 *  0 sent; 1 sent and the lock-step clock must be advanced by the caller (an untimed sender while
 *  every timed client waits); -2 take the pure-Python path (routes out of date, fault rules armed,
 *  bus-off); -3 a target's ring is full (back-pressure: the caller waits and retries); > 0x100: errno
 *  of the lock + 0x100. targets: a tuple of (slot index, extra flags). */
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
    PyObject *targets = args[4];
    long gseg = PyLong_AsLong(args[5]);
    uint32_t arb = (uint32_t)PyLong_AsUnsignedLong(args[6]);
    long flags = PyLong_AsLong(args[7]);
    long dlc = PyLong_AsLong(args[8]);
    if (PyErr_Occurred())
        return NULL;
    Py_buffer data;
    if (PyObject_GetBuffer(args[9], &data, PyBUF_SIMPLE) < 0)
        return NULL;
    if (!PyTuple_Check(targets) || data.len > off[R_DATA_SIZE]) {
        PyBuffer_Release(&data);
        PyErr_SetString(PyExc_ValueError, "send(): targets must be a tuple; data at most 64 bytes");
        return NULL;
    }
    Py_ssize_t ntargets = PyTuple_GET_SIZE(targets);
    int index[64], extra[64];
    if (ntargets > 64)
        ntargets = 64;
    for (Py_ssize_t k = 0; k < ntargets; k++) {
        PyObject *t = PyTuple_GET_ITEM(targets, k);
        index[k] = (int)PyLong_AsLong(PyTuple_GET_ITEM(t, 0));
        extra[k] = (int)PyLong_AsLong(PyTuple_GET_ITEM(t, 1));
    }
    if (PyErr_Occurred()) {
        PyBuffer_Release(&data);
        return NULL;
    }
    uint32_t *word = (uint32_t *)(base + off[H_LOCK]);
    int err = bus_lock(word, tid);
    if (err) {
        PyBuffer_Release(&data);
        return PyLong_FromLong(0x100 + err);
    }
    char *me = SLOT(base, sender);
    long status = 0;
    int wake[64], nwake = 0;
    int lockstep = (int)off[F_LOCKSTEP] == (int)U32(base, off[H_MODE]);
    uint64_t records = (uint64_t)off[L_RING_RECORDS];
    if (U32(base, off[H_GENERATION]) != generation || U32(base, off[H_NRULES]) || U32(me, off[S_BUSOFF])) {
        status = -2;
        goto out;
    }
    for (Py_ssize_t k = 0; k < ntargets; k++) {
        char *s = SLOT(base, index[k]);
        if (U64(s, off[S_HEAD]) - U64(s, off[S_TAIL]) >= records) {
            status = -3;
            goto out;
        }
    }
    int64_t t = lockstep ? I64(base, off[H_NOW]) + I64(base, off[H_QUANTUM]) : monotonic_ns() - I64(base, off[H_EPOCH]);
    uint64_t frames = U64(base, off[H_FRAMES]);
    U64(base, off[H_FRAMES]) = frames + 1;
    uint64_t submitted = U64(me, off[S_SUBMITTED]) + 1;
    U64(me, off[S_SUBMITTED]) = submitted;
    uint64_t seq = lockstep ? submitted : frames;
    for (Py_ssize_t k = 0; k < ntargets; k++) {
        char *s = SLOT(base, index[k]);
        uint64_t head = U64(s, off[S_HEAD]);
        char *rec = RING(base, index[k]) + (head % records) * off[L_RECORD_SIZE];
        memset(rec, 0, off[L_RECORD_SIZE]);
        *(int64_t *)(rec + off[R_T]) = t;
        *(uint64_t *)(rec + off[R_SEQ]) = seq;
        *(uint32_t *)(rec + off[R_ARB]) = arb;
        rec[off[R_FLAGS]] = (char)(flags | extra[k]);
        rec[off[R_DLC]] = (char)dlc;
        rec[off[R_GSEG]] = (char)gseg;
        rec[off[R_SENDER]] = (char)sender;
        rec[off[R_LENGTH]] = (char)data.len;
        memcpy(rec + off[R_DATA], data.buf, data.len);
        __atomic_store_n((uint64_t *)(s + off[S_HEAD]), head + 1, __ATOMIC_RELEASE);
        U64(s, off[S_DELIVERED]) += 1;
        if (extra[k] & off[F_WAKES]) {
            if (lockstep) {
                int64_t due = I64(s, off[S_DUE_AT]);
                if (due < 0 || t < due)
                    I64(s, off[S_DUE_AT]) = t;
            } else if (U32(s, off[S_WAITING])) {
                U32(s, off[S_WAITING]) = 0; /* one wake-up per wait: later frames find it awake */
                U32(s, off[S_FUTEX]) += 1;
                wake[nwake++] = index[k];
            }
        }
    }
    if (lockstep && U32(base, off[H_RUNNING]) == 0) {
        nwake = advance(base, wake, nwake);
        status = 1;
    }
out:
    bus_unlock(word, tid);
    PyBuffer_Release(&data);
    wake_slots(base, wake, nwake, -1);
    return PyLong_FromLong(status);
}

/* block(base, tid, index, wake_at, pending_due) -> (still blocked, futex value to wait on) or an int errno
 * A timed client waits in lock-step time: ring.py RingPort.wait_lockstep(). */
static PyObject *native_block(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    char *base;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "block() takes 5 arguments");
        return NULL;
    }
    if (parse_base(args[0], &base) < 0)
        return NULL;
    uint32_t tid = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    long index = PyLong_AsLong(args[2]);
    int64_t wake_at = PyLong_AsLongLong(args[3]);
    int64_t pending = PyLong_AsLongLong(args[4]);
    if (PyErr_Occurred())
        return NULL;
    uint32_t *word = (uint32_t *)(base + off[H_LOCK]);
    int err = bus_lock(word, tid);
    if (err)
        return PyLong_FromLong(err);
    char *s = SLOT(base, index);
    int wake[64], nwake = 0;
    U32(s, off[S_BLOCKED]) = 1;
    I64(s, off[S_WAKE_AT]) = wake_at;
    int64_t due = I64(s, off[S_DUE_AT]);
    if (pending >= 0 && (due < 0 || pending < due))
        I64(s, off[S_DUE_AT]) = pending;
    U32(base, off[H_RUNNING]) -= 1;
    if (U32(base, off[H_RUNNING]) == 0)
        nwake = advance(base, wake, 0);
    uint32_t blocked = U32(s, off[S_BLOCKED]);
    uint32_t expected = U32(s, off[S_FUTEX]);
    bus_unlock(word, tid);
    wake_slots(base, wake, nwake, (int)index);
    return Py_BuildValue("(kk)", (unsigned long)blocked, (unsigned long)expected);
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
    int wake[64];
    int nwake = advance(base, wake, 0);
    bus_unlock(word, tid);
    wake_slots(base, wake, nwake, -1);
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

static PyMethodDef methods[] = {
    {"lock", (PyCFunction)(void (*)(void))native_lock, METH_FASTCALL, "lock(address, tid) -> 0 or errno"},
    {"unlock", (PyCFunction)(void (*)(void))native_unlock, METH_FASTCALL, "unlock(address, tid) -> 0 or errno"},
    {"wait", (PyCFunction)(void (*)(void))native_wait, METH_FASTCALL,
     "wait(address, expected, timeout) -> 0 or errno"},
    {"wake", (PyCFunction)(void (*)(void))native_wake, METH_FASTCALL, "wake(address, count) -> 0 or errno"},
    {"configure", (PyCFunction)native_configure, METH_O, "configure(offsets): the bus layout"},
    {"send", (PyCFunction)(void (*)(void))native_send, METH_FASTCALL, "send a frame into its target rings"},
    {"block", (PyCFunction)(void (*)(void))native_block, METH_FASTCALL, "a timed client waits (lock-step)"},
    {"advance", (PyCFunction)(void (*)(void))native_advance, METH_FASTCALL, "run the lock-step clock"},
    {"prepare_sleep", (PyCFunction)(void (*)(void))native_prepare_sleep, METH_FASTCALL,
     "register a wait on the wall clock"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "hil._native", "futex primitives for hil.futex", -1,
                                    methods};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&module); }
