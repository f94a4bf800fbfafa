/* What the three files of hil._native share: the futex system call, and the functions of
 * hil/_native_futex.c and hil/_native_messages.c that hil/_native.c registers. */
#ifndef HIL_NATIVE_H
#define HIL_NATIVE_H
#include <Python.h>
#include <stdint.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

static inline long sys_futex(uint32_t *addr, int op, uint32_t val, const struct timespec *ts)
{
    return syscall(SYS_futex, addr, op, val, ts, NULL, 0);
}

PyObject *native_lock(PyObject *self, PyObject *const *args, Py_ssize_t nargs);
PyObject *native_unlock(PyObject *self, PyObject *const *args, Py_ssize_t nargs);
PyObject *native_wait(PyObject *self, PyObject *const *args, Py_ssize_t nargs);
PyObject *native_wake(PyObject *self, PyObject *const *args, Py_ssize_t nargs);

PyObject *native_configure_messages(PyObject *self, PyObject *const *args, Py_ssize_t nargs);
PyObject *native_message(PyObject *self, PyObject *const *args, Py_ssize_t nargs);
PyObject *native_record_message(PyObject *self, PyObject *const *args, Py_ssize_t nargs);
PyObject *native_order_key(PyObject *self, PyObject *const *args, Py_ssize_t nargs);

#endif
