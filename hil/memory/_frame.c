/* The compiled store of hil/memory/records.py's RecordWriter: a record's next copy, framed and copied in.
 *
 * store(mapping, a, b, pack, values) does what RecordWriter.store's Python path does, in one call instead
 * of four: the live seq word at byte a (little-endian u32) + 1, the body pack(seq, *values) (the block's
 * own precompiled struct, called as Python calls it), the CRC-32 of the body (zlib's crc32, the function
 * Python's zlib.crc32 calls, from 0), and the body and its CRC copied into mapping[a:b] with one memcpy,
 * as the slice assignment does. The doorbell stays on the Python side. HIL_PURE_PYTHON=1 selects the
 * Python path; tests/memory/test_memory_frame.py compares the two byte for byte.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>
#include <zlib.h>

#define MAX_RECORD 256 /* bytes: the largest record of the memory's layouts is well below */

static PyObject *store(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "store(mapping, a, b, pack, values)");
        return NULL;
    }
    Py_ssize_t a = PyLong_AsSsize_t(args[1]);
    Py_ssize_t b = PyLong_AsSsize_t(args[2]);
    if ((a == -1 || b == -1) && PyErr_Occurred())
        return NULL;
    /* any iterable, as *values takes it (a list or a tuple as it is) */
    PyObject *values = PySequence_Fast(args[4], "store: values must be iterable");
    if (values == NULL)
        return NULL;
    Py_buffer view;
    if (PyObject_GetBuffer(args[0], &view, PyBUF_WRITABLE) < 0) {
        Py_DECREF(values);
        return NULL;
    }
    PyObject *result = NULL, *call = NULL, *body = NULL;
    if (a < 0 || b - a < 8 || b - a > MAX_RECORD || b > view.len) {
        PyErr_SetString(PyExc_ValueError, "store: the record's span is outside the mapping");
        goto done;
    }
    unsigned char *p = (unsigned char *)view.buf + a;
    uint32_t seq = (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
    seq += 1; /* (seq + 1) & 0xFFFFFFFF */
    Py_ssize_t n = PySequence_Fast_GET_SIZE(values);
    call = PyTuple_New(n + 1);
    if (call == NULL)
        goto done;
    PyObject *seq_obj = PyLong_FromUnsignedLong(seq);
    if (seq_obj == NULL)
        goto done;
    PyTuple_SET_ITEM(call, 0, seq_obj);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = PySequence_Fast_GET_ITEM(values, i);
        Py_INCREF(v);
        PyTuple_SET_ITEM(call, i + 1, v);
    }
    body = PyObject_Call(args[3], call, NULL);
    if (body == NULL)
        goto done;
    if (!PyBytes_Check(body) || PyBytes_GET_SIZE(body) != b - a - 4) {
        PyErr_SetString(PyExc_ValueError, "store: pack gave no body of the record's size");
        goto done;
    }
    Py_ssize_t size = PyBytes_GET_SIZE(body);
    unsigned char copy[MAX_RECORD];
    memcpy(copy, PyBytes_AS_STRING(body), (size_t)size);
    uint32_t crc = (uint32_t)crc32(0L, copy, (uInt)size);
    copy[size] = (unsigned char)crc;
    copy[size + 1] = (unsigned char)(crc >> 8);
    copy[size + 2] = (unsigned char)(crc >> 16);
    copy[size + 3] = (unsigned char)(crc >> 24);
    memcpy(p, copy, (size_t)(size + 4));
    result = Py_None;
    Py_INCREF(result);
done:
    Py_XDECREF(body);
    Py_XDECREF(call);
    Py_DECREF(values);
    PyBuffer_Release(&view);
    return result;
}

static PyMethodDef methods[] = {
    {"store", (PyCFunction)(void (*)(void))store, METH_FASTCALL,
     "store(mapping, a, b, pack, values): a record's next copy (seq + 1, pack(seq, *values), CRC-32)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_frame", NULL, -1, methods};

PyMODINIT_FUNC PyInit__frame(void) { return PyModule_Create(&module); }
