/* The futex primitives of hil.futex (the same protocol as its ctypes path, without ctypes), for
 * hil._native (hil/_native.c registers them): lock/unlock speak the kernel's PI-futex protocol (the
 * word holds the owner's thread id), wait/wake the plain and bitset waits. Every call returns 0 or an
 * errno; hil/futex.py turns errors into exceptions and retries.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <errno.h>
#include <linux/futex.h>
#include <stdint.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

#include "_native.h"

static int parse_addr(PyObject *obj, uint32_t **addr)
{
    unsigned long long a = PyLong_AsUnsignedLongLong(obj);
    if (a == (unsigned long long)-1 && PyErr_Occurred())
        return -1;
    *addr = (uint32_t *)(uintptr_t)a;
    return 0;
}

PyObject *native_lock(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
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

PyObject *native_unlock(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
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

/* wait(address, expected, timeout[, bits]) -> 0 or errno: sleep while *address == expected, at most
 * timeout s; with bits, FUTEX_WAIT_BITSET (woken only by a wake whose bits share one of them). */
PyObject *native_wait(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    uint32_t *addr;
    if ((nargs != 3 && nargs != 4) || parse_addr(args[0], &addr) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "wait(address, expected, timeout[, bits])");
        return NULL;
    }
    uint32_t expected = (uint32_t)PyLong_AsUnsignedLong(args[1]);
    double timeout = PyFloat_AsDouble(args[2]);
    uint32_t bits = nargs == 4 ? (uint32_t)PyLong_AsUnsignedLong(args[3]) : 0;
    if (PyErr_Occurred())
        return NULL;
    struct timespec ts;
    int op = FUTEX_WAIT;
    if (bits) {
        op = FUTEX_WAIT_BITSET;
        clock_gettime(CLOCK_MONOTONIC, &ts); /* FUTEX_WAIT_BITSET takes an absolute time */
    } else {
        ts.tv_sec = 0;
        ts.tv_nsec = 0;
    }
    long long ns = (long long)ts.tv_nsec + (long long)(timeout * 1e9);
    ts.tv_sec += (time_t)(ns / 1000000000LL);
    ts.tv_nsec = (long)(ns % 1000000000LL);
    long r;
    int err = 0;
    Py_BEGIN_ALLOW_THREADS
    r = syscall(SYS_futex, addr, op, expected, &ts, NULL, bits);
    if (r == -1)
        err = errno;
    Py_END_ALLOW_THREADS
    if (err == EAGAIN || err == ETIMEDOUT || err == EINTR)
        err = 0;
    return PyLong_FromLong(err);
}

/* wake(address, count[, bits]) -> 0 or errno: wake up to count waiters (with bits: FUTEX_WAKE_BITSET). */
PyObject *native_wake(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    uint32_t *addr;
    if ((nargs != 2 && nargs != 3) || parse_addr(args[0], &addr) < 0) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "wake(address, count[, bits])");
        return NULL;
    }
    int count = (int)PyLong_AsLong(args[1]);
    uint32_t bits = nargs == 3 ? (uint32_t)PyLong_AsUnsignedLong(args[2]) : 0;
    if (PyErr_Occurred())
        return NULL;
    long r = bits ? syscall(SYS_futex, addr, FUTEX_WAKE_BITSET, count, NULL, NULL, bits)
                  : sys_futex(addr, FUTEX_WAKE, (uint32_t)count, NULL);
    return PyLong_FromLong(r == -1 ? errno : 0);
}
