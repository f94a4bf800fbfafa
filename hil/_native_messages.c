/* The receive path's can.Message objects, built in C for hil._native (hil/_native.c registers these
 * functions): a received record becomes the object wire.decode_frame builds, and the lock-step order's
 * sort key is made for it, without a Python frame per frame.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <string.h>

#include "_native.h"

/* The receive path's can.Message, built here: configure_messages(cls, flag bits, slot names) once, then
 * message(time_ns, arb, flags, dlc, data, channel) for each frame: the object wire.decode_frame builds
 * (its slots filled directly, no __init__), at a third of the cost. */
enum { M_TIMESTAMP, M_ARB, M_EXTENDED, M_REMOTE, M_ERROR, M_FD, M_BRS, M_ESI, M_RX, M_DLC, M_DATA, M_CHANNEL, M_COUNT };
static PyTypeObject *message_type;
static PyObject *message_names[M_COUNT];
static Py_ssize_t message_offsets[M_COUNT]; /* of each __slots__ member in the object, or -1: set as an attribute */
static long flag_bits[7]; /* EXTENDED, REMOTE, ERROR_FRAME, FD, BRS, ESI, OWN */

PyObject *native_configure_messages(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 3 || !PyType_Check(args[0]) || !PyTuple_Check(args[1]) || PyTuple_GET_SIZE(args[1]) != 7 ||
        !PyTuple_Check(args[2]) || PyTuple_GET_SIZE(args[2]) != M_COUNT) {
        PyErr_SetString(PyExc_TypeError, "configure_messages(cls, 7 flag bits, 12 slot names)");
        return NULL;
    }
    for (int i = 0; i < 7; i++) {
        flag_bits[i] = PyLong_AsLong(PyTuple_GET_ITEM(args[1], i));
        if (PyErr_Occurred())
            return NULL;
    }
    for (int i = 0; i < M_COUNT; i++) {
        PyObject *name = PyTuple_GET_ITEM(args[2], i);
        if (!PyUnicode_Check(name)) {
            PyErr_SetString(PyExc_TypeError, "slot names are strings");
            return NULL;
        }
        Py_INCREF(name);
        PyUnicode_InternInPlace(&name);
        Py_XSETREF(message_names[i], name);
        /* a plain __slots__ member is stored straight into the new object, as its descriptor would */
        PyObject *descr = _PyType_Lookup((PyTypeObject *)args[0], name);
        message_offsets[i] = -1;
        if (descr != NULL && Py_IS_TYPE(descr, &PyMemberDescr_Type)) {
            PyMemberDef *member = ((PyMemberDescrObject *)descr)->d_member;
            if (member->type == T_OBJECT_EX && !(member->flags & READONLY))
                message_offsets[i] = member->offset;
        }
    }
    Py_INCREF(args[0]);
    Py_XSETREF(message_type, (PyTypeObject *)args[0]);
    Py_RETURN_NONE;
}

static int set_slot(PyObject *msg, int which, PyObject *value)
{
    if (value == NULL)
        return -1;
    if (message_offsets[which] >= 0) { /* a fresh object's slot holds nothing yet: it takes the reference */
        *(PyObject **)((char *)msg + message_offsets[which]) = value;
        return 0;
    }
    int rc = PyObject_SetAttr(msg, message_names[which], value);
    Py_DECREF(value);
    return rc;
}

PyObject *native_message(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (message_type == NULL || nargs != 6 || !PyBytes_Check(args[4])) {
        PyErr_SetString(PyExc_TypeError,
                        "message(time_ns, arb, flags, dlc, data: bytes, channel) after configure_messages");
        return NULL;
    }
    long long t = PyLong_AsLongLong(args[0]);
    long flags = PyLong_AsLong(args[2]);
    if (PyErr_Occurred())
        return NULL;
    PyObject *empty = PyTuple_New(0);
    if (empty == NULL)
        return NULL;
    PyObject *msg = message_type->tp_new(message_type, empty, NULL);
    Py_DECREF(empty);
    if (msg == NULL)
        return NULL;
    Py_INCREF(args[1]);
    Py_INCREF(args[3]);
    Py_INCREF(args[5]);
    if (set_slot(msg, M_TIMESTAMP, PyFloat_FromDouble((double)t / 1e9)) < 0 || set_slot(msg, M_ARB, args[1]) < 0 ||
        set_slot(msg, M_EXTENDED, PyBool_FromLong(flags & flag_bits[0])) < 0 ||
        set_slot(msg, M_REMOTE, PyBool_FromLong(flags & flag_bits[1])) < 0 ||
        set_slot(msg, M_ERROR, PyBool_FromLong(flags & flag_bits[2])) < 0 ||
        set_slot(msg, M_FD, PyBool_FromLong(flags & flag_bits[3])) < 0 ||
        set_slot(msg, M_BRS, PyBool_FromLong(flags & flag_bits[4])) < 0 ||
        set_slot(msg, M_ESI, PyBool_FromLong(flags & flag_bits[5])) < 0 ||
        set_slot(msg, M_RX, PyBool_FromLong(!(flags & flag_bits[6]))) < 0 || set_slot(msg, M_DLC, args[3]) < 0 ||
        set_slot(msg, M_DATA, PyByteArray_FromStringAndSize(PyBytes_AS_STRING(args[4]),
                                                            PyBytes_GET_SIZE(args[4]))) < 0 ||
        set_slot(msg, M_CHANNEL, args[5]) < 0) {
        Py_DECREF(msg);
        return NULL;
    }
    return msg;
}

/* record_message(channels, record) -> can.Message: message() for a record as pull() returns it (t, seq, arb,
 * flags, dlc, gseg, sender, length, data), its channel channels.get(gseg): ring.py RingPort.message in one
 * call, without its Python frame (every received frame passes here). */
PyObject *native_record_message(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2 || !PyDict_Check(args[0]) || !PyTuple_Check(args[1]) || PyTuple_GET_SIZE(args[1]) != 9 ||
        !PyBytes_Check(PyTuple_GET_ITEM(args[1], 8))) {
        PyErr_SetString(PyExc_TypeError, "record_message(channels: dict, record: 9-tuple with bytes data)");
        return NULL;
    }
    PyObject *rec = args[1];
    PyObject *data = PyTuple_GET_ITEM(rec, 8);
    Py_ssize_t length = PyLong_AsSsize_t(PyTuple_GET_ITEM(rec, 7));
    if (length == -1 && PyErr_Occurred())
        return NULL;
    if (length < 0)
        length = 0; /* the lengths are a record's unsigned byte: never negative */
    PyObject *channel = PyDict_GetItemWithError(args[0], PyTuple_GET_ITEM(rec, 5));
    if (channel == NULL) {
        if (PyErr_Occurred())
            return NULL;
        channel = Py_None;
    }
    PyObject *sliced = length >= PyBytes_GET_SIZE(data) ? (Py_INCREF(data), data)
                                                        : PyBytes_FromStringAndSize(PyBytes_AS_STRING(data), length);
    if (sliced == NULL)
        return NULL;
    PyObject *call[6] = {PyTuple_GET_ITEM(rec, 0), PyTuple_GET_ITEM(rec, 2), PyTuple_GET_ITEM(rec, 3),
                         PyTuple_GET_ITEM(rec, 4), sliced, channel};
    PyObject *msg = native_message(self, call, 6);
    Py_DECREF(sliced);
    return msg;
}

/* order_key(parts, record) -> (t, priority, sender name, seq): ring.py RingPort._key in lock-step, the
 * middle looked up in parts[sender, arb, flags] (shared_bus._OrderParts, which makes a missing one). The
 * sort of every instant's frames calls it once per frame. */
PyObject *native_order_key(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2 || !PyTuple_Check(args[1]) || PyTuple_GET_SIZE(args[1]) < 7) {
        PyErr_SetString(PyExc_TypeError, "order_key(parts, record)");
        return NULL;
    }
    PyObject *rec = args[1];
    PyObject *which = PyTuple_Pack(3, PyTuple_GET_ITEM(rec, 6), PyTuple_GET_ITEM(rec, 2), PyTuple_GET_ITEM(rec, 3));
    if (which == NULL)
        return NULL;
    PyObject *part = PyObject_GetItem(args[0], which);
    Py_DECREF(which);
    if (part == NULL)
        return NULL;
    if (!PyTuple_Check(part) || PyTuple_GET_SIZE(part) != 2) {
        Py_DECREF(part);
        PyErr_SetString(PyExc_TypeError, "order_key(): a part is (priority, name)");
        return NULL;
    }
    PyObject *key = PyTuple_Pack(4, PyTuple_GET_ITEM(rec, 0), PyTuple_GET_ITEM(part, 0), PyTuple_GET_ITEM(part, 1),
                                 PyTuple_GET_ITEM(rec, 1));
    Py_DECREF(part);
    return key;
}
