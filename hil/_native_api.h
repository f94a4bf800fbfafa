/* hil._native's C API: the ring transport's lock-step steps for a node loop compiled in another extension
 * (hil/uniq/_fast.c), so that a whole sample runs without a Python frame. The same operations as the
 * Python-facing send/block/pull of hil/_native.c (they call these), the same protocol as hil/bus/ring.py.
 *
 * An extension gets the table with hil_native_api_import() (a PyCapsule of hil._native); the layout
 * offsets are those hil/bus/ring.py gave hil._native.configure(), so nothing of the layout is restated.
 */
#ifndef HIL_NATIVE_API_H
#define HIL_NATIVE_API_H
#include <Python.h>
#include <stdint.h>

#define HIL_NATIVE_API_CAPSULE "hil._native._api"
#define HIL_NATIVE_API_VERSION 4
#define HIL_MAX_TARGETS 64

/* A frame to write: its targets (slot index, extra flags: SharedBus.native_routes) and fields. */
struct hil_frame {
    int ntargets;
    int index[HIL_MAX_TARGETS];
    int extra[HIL_MAX_TARGETS];
    long gseg;
    uint32_t arb;
    long flags;
    long dlc;
    const void *data;
    Py_ssize_t len;
};

/* A received record (hil/bus/shm.py RECORD), data copied out of the ring. */
struct hil_record {
    int64_t t;
    uint64_t seq;
    uint32_t arb;
    int flags, dlc, gseg, sender, length;
    unsigned char data[64];
};

struct hil_native_api {
    int version;
    /* block: a timed client writes its frames of this instant and waits in lock-step time (RingPort.
     * wait_lockstep's locked part). 0 with *blocked, *expected (the slot's futex value) and *word (its
     * clock word) set; -2/-3: the frames cannot take the fast path (nothing written, not blocked); else
     * the lock's errno. Frames routed for an older generation get their targets computed again in place. */
    int (*block)(char *base, uint32_t tid, long index, int64_t wake_at, int64_t pending, uint32_t generation,
                 struct hil_frame *frames, int n, uint32_t *blocked, uint32_t *expected, uint32_t *word);
    /* sleep_on_clock: sleep (the GIL released) until the slot's futex value moves past expected
     * (RingPort._sleep_on_clock); alive() is called every half second the clock stands, signal handlers
     * after every wake-up. 0, or -1 with the exception alive or a handler raised set. */
    int (*sleep_on_clock)(char *base, long index, uint32_t expected, uint32_t word, PyObject *alive);
    /* pending: records in the slot's ring (head - tail), without taking them; UINT64_MAX once overrun. */
    uint64_t (*pending)(char *base, long index);
    /* peek: the k-th record waiting in the slot's ring (k < pending), copied, not taken. */
    void (*peek)(char *base, long index, uint64_t k, struct hil_record *out);
    /* take: drop the first n records of the ring (after peek). */
    void (*take)(char *base, long index, uint64_t n);
    int64_t (*now_ns)(char *base);      /* the bus clock: the header's now (lock-step), the wall (paced) */
    uint32_t (*generation)(char *base); /* the routing generation routes are valid for */
    int64_t (*quantum_ns)(char *base);
    /* parse_targets: a route's targets, ((slot index, extra flags), ...) as SharedBus.native_routes holds
     * them, into f; 0, or -1 with an exception set. */
    int (*parse_targets)(PyObject *targets, struct hil_frame *f);
    /* lockstep: 1 on a lock-step bus (block and sleep_on_clock), 0 paced (wait_wall). */
    int (*lockstep)(char *base);
    /* wait_wall: a client on a paced bus writes its frames now (stamped with the bus clock, waking their
     * receivers) and, with nothing in its ring, sleeps (the GIL released) until a waking frame comes or the
     * bus clock reaches wake_at ns (RingPort.wait_wall, without its poll); *now gets the bus clock after.
     * alive() is called every half second of sleep, signal handlers after each wake-up. 0; -2/-3 as block
     * (nothing written, no sleep); > 0 the lock's errno; -1 with an exception set. */
    int (*wait_wall)(char *base, uint32_t tid, long index, int64_t wake_at, uint32_t generation,
                     struct hil_frame *frames, int n, PyObject *alive, int64_t *now);
};

static inline const struct hil_native_api *hil_native_api_import(void)
{
    const struct hil_native_api *api = (const struct hil_native_api *)PyCapsule_Import(HIL_NATIVE_API_CAPSULE, 0);
    if (api != NULL && api->version != HIL_NATIVE_API_VERSION) {
        PyErr_Format(PyExc_ImportError, "hil._native C API version %d, this extension needs %d", api->version,
                     HIL_NATIVE_API_VERSION);
        return NULL;
    }
    return api;
}

#endif
