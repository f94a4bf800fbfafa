/* The joint card's steady state compiled: JointCard.sample (hil/joint_card/card.py) of a SYNC consumer in
 * lock-step time, many samples per call, on hil._native's C API (hil/_native_api.h): the wait for SYNC and
 * the drive's feedback, the global memory's reads (commands, exchange entries), the A/D, the firmware
 * model's inputs, the model itself (its Python step, through FirmwareSlot.run), the D/A, RPDO1 and the
 * controlword's refresh, the status block, the exchange entry, the log and the heartbeat. The Python side
 * (hil/joint_card/compiled.py, CompiledCardLoop) runs it while the servo is on with the model running and
 * sets every constant and the state before each call.
 *
 * A sample that is not the steady state's is handed to the Python path at a point where it resumes it
 * exactly: before SYNC with the SYNC wait's deadlines (JointCard._sync_wait), after SYNC as the card's
 * pending SYNC, the frames not taken back in the port's queue. The frames, records and instants are the
 * Python path's, bit for bit (built with -ffp-contract=off).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>
#include <zlib.h>

#include "../_loop_queue.h"
#include "../_native_api.h"

static const struct hil_native_api *api;

/* Why run() returned (hil/joint_card/compiled.py names them) */
enum { R_BATCH = 0, R_UNTIL = 1, R_BEFORE_SYNC = 2, R_AFTER_SYNC = 3, R_SYNC_LOST = 4, R_BLOCK = 5, R_STOPPED = 6 };

#define BATCH 256 /* samples per call at most: the loop figures and the state go to Python after each call */
#define MAX_AXES 8
#define MAX_RECORDS 16
#define MAX_LAYOUTS 8
#define MAX_STATES 16
#define MAX_BODY 256
#define OUT_MAX 8
enum { K_COMMAND = 0, K_CONTROL = 1, K_HEARTBEAT = 2, K_COUNT = 3 };

struct field {
    int offset, size, is_signed;
};

static long long get_field(const unsigned char *p, struct field f)
{
    unsigned long long u = 0;
    for (int b = 0; b < f.size; b++)
        u |= (unsigned long long)p[f.offset + b] << (8 * b);
    if (f.is_signed && f.size < 8 && (u >> (8 * f.size - 1)) & 1)
        u |= ~0ULL << (8 * f.size);
    return (long long)u;
}

static void put_field(unsigned char *p, struct field f, long long value)
{
    unsigned long long u = (unsigned long long)value;
    for (int b = 0; b < f.size; b++)
        p[f.offset + b] = (unsigned char)(u >> (8 * b));
}

/* Python's int % for a positive modulus */
static long long pymod(long long a, long long m)
{
    long long r = a % m;
    return r < 0 ? r + m : r;
}

/* a record the card writes: where it is, its last body (the fields it does not change stay as they are) */
struct record {
    Py_ssize_t a, size;
    unsigned char body[MAX_BODY];
};

/* a TPDO layout the card reads (feedback.py FeedbackLayout): its COB-ID and length, where its values are */
struct layout {
    long long cob, length, per_sample;
    int has_sw, has_position, has_counter, has_monitor;
    struct field sw, position, counter, monitor;
};

struct out {
    int kind, len;
    unsigned char data[8];
};

typedef struct {
    PyObject_HEAD
    char *base;
    long index_slot;
    uint32_t tid;
    int64_t never;
    uint32_t generation;
    int64_t held_ns;
    long long wakes_flag, reject_flags;
    long can_gseg;
    struct hil_frame route[K_COUNT];
    int routed[K_COUNT];
    int n_out;
    struct out out[OUT_MAX];
    /* Python objects: the card (its stop flag), the slot (its pending image, its run), the download service, the
     * lock the slot is used under, SampleInputs */
    PyObject *card, *slot, *service, *lock_acquire, *lock_release, *inputs_type, *slot_run;
    PyObject *last_inputs, *last_outputs;
    /* the memory: its mapping (a buffer taken for each run() only: the memory closes between them) */
    PyObject *memory_object;
    Py_buffer memory;
    int has_memory;
    Py_ssize_t memory_len;
    /* the reads (SampleReads: the commands of every axis, the other cards' exchange entries) */
    int n_reads;
    Py_ssize_t read_a[MAX_RECORDS], read_size[MAX_RECORDS];
    long long axes, index, axis;
    struct field own_servo, own_reset, own_mode, own_algo, own_feedforward, own_setpoint;
    int own_record;
    int sp_record[MAX_AXES];
    struct field sp_pos[MAX_AXES], sp_vel[MAX_AXES];
    int n_others;
    long long other_axis[MAX_AXES];
    int other_record[MAX_AXES];
    struct field x_sync[MAX_AXES], x_prev_pos[MAX_AXES], x_prev_vel[MAX_AXES], x_pos[MAX_AXES], x_vel[MAX_AXES];
    /* the writes */
    struct record status, exchange, log_card;
    struct field s_seq, s_card_state, s_fault, s_drive_state, s_position, s_velocity, s_dac, s_adc, s_encoder;
    struct field s_cycles, s_counter, s_overruns, s_heartbeat;
    struct field e_counter, e_sync, e_pos, e_vel, e_prev_pos, e_prev_vel, e_card_state;
    Py_ssize_t log_a0, log_stride, log_size, host_a, host_size;
    long long log_capacity;
    unsigned char log_body[MAX_BODY];
    struct field l_index, l_counter, l_pos, l_setpoint, l_vel, l_dac, l_adc, c_head, c_overruns, h_tail;
    /* the feedback layouts and the CiA 402 states (protocol.py _STATE_PATTERNS: mask, pattern, flags) */
    int n_layouts;
    struct layout layouts[MAX_LAYOUTS];
    int n_states;
    long long st_mask[MAX_STATES], st_pattern[MAX_STATES], st_flags[MAX_STATES];
    /* constants */
    double period, feedback_timeout, sync_timeout, lsb, adc_low, v_max, per_unit[MAX_AXES];
    double monitor_v_per_rpm, rad_s_per_rpm, ratio;
    long long code_min, code_max, counter_modulus, counter_half, counter_plausible, sync_cob, emcy_cob, heartbeat_cob;
    long long servo_on, mode_mask, feedforward_mask, algo_seen, algo_stop, reset_seen, uses_dac, cycles;
    long long controlword_on, refresh_samples, heartbeat_every, has_heartbeat, heartbeat_byte, f_can, f_ad_range, f_overrun;
    long long f_da_saturated, f_download, download_error, s_running, s_downloading;
    /* state */
    long long statusword, has_statusword, enabled, faulted, position_counts, has_base, counter, has_counter;
    long long got_sample, last_sync_set, sample_counter, overrun_count, has_prev_sp, cw_sent, cw_has_sent, cw_age;
    long long adc_code, dac_code, log_head, log_overruns, log_tail;
    double monitor_volts, last_sync, prev_sp_vel[MAX_AXES];
    long long samples, rpdos, log_dropped, model_overruns, feedback_missing;
    double compute_s, compute_max_s;
    /* the model's compiled twin (twin 1: firmware_models/pid.py PidModel._step with the base class's step), its
     * gains and state, and the last sample's inputs and outputs for the Python side to build */
    long long twin, pid_overrun, pid_samples, pid_overruns, last_counter;
    double pid_kp, pid_kd, pid_ki_t, pid_ilim, pid_umax, pid_integral, last_command;
    double last_sp_pos[MAX_AXES], last_sp_vel[MAX_AXES], last_acc[MAX_AXES], last_jp[MAX_AXES], last_jv[MAX_AXES];
    double last_position, last_velocity, last_u, last_e, last_i;
    long long last_sat, last_twin_ran;
    /* what run() handed back: the deadlines of the SYNC wait (R_BEFORE_SYNC), the SYNC record (R_AFTER_SYNC) */
    double resume_look, resume_give_up;
    struct hil_record sync_rec;
    struct lq q; /* records pulled and not taken (handed to the Python path with held()) */
    long long why_line;
    int n_rows;
    double rows[BATCH][3];
    long long rows_late[BATCH];
    double late_after;
} CardLoop;

#define HAND(c)                    \
    do {                           \
        (c)->why_line = __LINE__; \
        return 0;                  \
    } while (0)

static double monotonic(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

/* the card, its slot and lock refer back to the card's loop (JointCard.fast): a cycle the collector breaks */
static int CardLoop_traverse(CardLoop *self, visitproc visit, void *arg)
{
    Py_VISIT(self->memory_object);
    Py_VISIT(self->card);
    Py_VISIT(self->slot);
    Py_VISIT(self->service);
    Py_VISIT(self->lock_acquire);
    Py_VISIT(self->lock_release);
    Py_VISIT(self->inputs_type);
    Py_VISIT(self->slot_run);
    Py_VISIT(self->last_inputs);
    Py_VISIT(self->last_outputs);
    return 0;
}

static int CardLoop_clear(CardLoop *self)
{
    Py_CLEAR(self->memory_object);
    Py_CLEAR(self->card);
    Py_CLEAR(self->slot);
    Py_CLEAR(self->service);
    Py_CLEAR(self->lock_acquire);
    Py_CLEAR(self->lock_release);
    Py_CLEAR(self->inputs_type);
    Py_CLEAR(self->slot_run);
    Py_CLEAR(self->last_inputs);
    Py_CLEAR(self->last_outputs);
    return 0;
}

static void CardLoop_dealloc(CardLoop *self)
{
    PyObject_GC_UnTrack(self);
    if (self->has_memory)
        PyBuffer_Release(&self->memory);
    CardLoop_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int CardLoop_init(CardLoop *self, PyObject *args, PyObject *kw)
{
    static char *names[] = {"base", "index", "tid", "never", "memory", "card", "slot", "service", "lock",
                            "inputs_type", NULL};
    unsigned long long base;
    unsigned long tid;
    long long never;
    PyObject *memory, *card, *slot, *service, *lock, *inputs_type;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "KlkLOOOOOO", names, &base, &self->index_slot, &tid, &never, &memory,
                                     &card, &slot, &service, &lock, &inputs_type))
        return -1;
    self->base = (char *)(uintptr_t)base;
    self->tid = (uint32_t)tid;
    self->never = never;
    if (PyObject_GetBuffer(memory, &self->memory, PyBUF_WRITABLE) < 0)
        return -1;
    self->memory_len = self->memory.len;
    PyBuffer_Release(&self->memory);
    Py_XSETREF(self->memory_object, Py_NewRef(memory));
    PyObject *acquire = PyObject_GetAttrString(lock, "acquire"), *release = PyObject_GetAttrString(lock, "release");
    PyObject *run = PyObject_GetAttrString(slot, "run");
    if (acquire == NULL || release == NULL || run == NULL) {
        Py_XDECREF(acquire);
        Py_XDECREF(release);
        Py_XDECREF(run);
        return -1;
    }
    Py_XSETREF(self->lock_acquire, acquire);
    Py_XSETREF(self->lock_release, release);
    Py_XSETREF(self->slot_run, run);
    Py_XSETREF(self->card, Py_NewRef(card));
    Py_XSETREF(self->slot, Py_NewRef(slot));
    Py_XSETREF(self->service, Py_NewRef(service));
    Py_XSETREF(self->inputs_type, Py_NewRef(inputs_type));
    memset(self->route, 0, sizeof self->route);
    memset(self->routed, 0, sizeof self->routed);
    if (api == NULL && (api = hil_native_api_import()) == NULL)
        return -1;
    return 0;
}

/* ---- the parts of a sample ------------------------------------------------------------------------------- */

static int in_memory(CardLoop *c, Py_ssize_t a, Py_ssize_t size)
{
    return a >= 0 && size > 0 && size <= MAX_BODY && a + size <= c->memory_len;
}

/* a checksummed record's copy: 1 when its CRC-32 checks */
static int read_record(CardLoop *c, Py_ssize_t a, Py_ssize_t size, unsigned char *copy)
{
    memcpy(copy, (unsigned char *)c->memory.buf + a, (size_t)size);
    uint32_t crc = (uint32_t)crc32(0L, copy, (uInt)(size - 4));
    uint32_t stored = (uint32_t)copy[size - 4] | (uint32_t)copy[size - 3] << 8 | (uint32_t)copy[size - 2] << 16 |
                      (uint32_t)copy[size - 1] << 24;
    return crc == stored;
}

/* RecordWriter.store: seq + 1 (from the mapping), the body, its CRC-32, one copy into the mapping */
static void store_record(CardLoop *c, Py_ssize_t a, Py_ssize_t size, unsigned char *body, struct field seq)
{
    unsigned char *p = (unsigned char *)c->memory.buf + a;
    long long now = get_field(p, seq);
    put_field(body, seq, (long long)(((unsigned long long)now + 1) & 0xFFFFFFFFULL));
    uint32_t crc = (uint32_t)crc32(0L, body, (uInt)(size - 4));
    body[size - 4] = (unsigned char)crc;
    body[size - 3] = (unsigned char)(crc >> 8);
    body[size - 2] = (unsigned char)(crc >> 16);
    body[size - 1] = (unsigned char)(crc >> 24);
    memcpy(p, body, (size_t)size);
}

/* converters.py volts_to_code: (code, saturated) */
static long long volts_to_code(CardLoop *c, double volts, int *saturated)
{
    *saturated = 0;
    if (c->adc_low < volts && volts < c->v_max) {
        long long code = (long long)floor(volts / c->lsb + 0.5);
        if (code > c->code_max) {
            *saturated = 1;
            return c->code_max;
        }
        if (code < c->code_min) {
            *saturated = 1;
            return c->code_min;
        }
        return code;
    }
    *saturated = 1;
    if (isnan(volts))
        return 0;
    return volts >= c->v_max ? c->code_max : c->code_min;
}

/* the feedback layout of a record, or NULL */
static const struct layout *layout_of(CardLoop *c, const struct hil_record *r)
{
    if (r->gseg != c->can_gseg || (r->flags & c->reject_flags))
        return NULL;
    for (int k = 0; k < c->n_layouts; k++)
        if (c->layouts[k].cob == r->arb && c->layouts[k].length == r->length)
            return &c->layouts[k];
    return NULL;
}

static int is_sync(CardLoop *c, const struct hil_record *r)
{
    return r->gseg == c->can_gseg && r->arb == c->sync_cob && !(r->flags & c->reject_flags) && r->length <= 1;
}

/* the feedback the card keeps (feedback.py DriveFeedback), as a value */
struct feedback {
    long long statusword, has_statusword, enabled, faulted, position_counts, has_base, counter, has_counter;
    long long got_sample;
    double monitor_volts;
};

static void get_feedback(CardLoop *c, struct feedback *f)
{
    f->statusword = c->statusword, f->has_statusword = c->has_statusword, f->enabled = c->enabled;
    f->faulted = c->faulted, f->position_counts = c->position_counts, f->has_base = c->has_base;
    f->counter = c->counter, f->has_counter = c->has_counter, f->got_sample = c->got_sample;
    f->monitor_volts = c->monitor_volts;
}

static void set_feedback(CardLoop *c, const struct feedback *f)
{
    c->statusword = f->statusword, c->has_statusword = f->has_statusword, c->enabled = f->enabled;
    c->faulted = f->faulted, c->position_counts = f->position_counts, c->has_base = f->has_base;
    c->counter = f->counter, c->has_counter = f->has_counter, c->got_sample = f->got_sample;
    c->monitor_volts = f->monitor_volts;
}

/* DriveFeedback.take: 0 where it is the Python path's (a counter jump: it logs and waits for the base) */
static int take(CardLoop *c, struct feedback *f, const struct layout *l, const struct hil_record *r)
{
    if (l->has_sw) {
        long long sw = get_field(r->data, l->sw);
        if (!f->has_statusword || sw != f->statusword) {
            f->statusword = sw, f->has_statusword = 1;
            long long flags = 0;
            for (int k = 0; k < c->n_states; k++)
                if ((sw & c->st_mask[k]) == c->st_pattern[k]) {
                    flags = c->st_flags[k];
                    break;
                }
            f->enabled = flags & 1, f->faulted = (flags & 2) != 0;
        }
    }
    if (l->has_position) {
        long long position = get_field(r->data, l->position);
        f->position_counts = position;
        f->counter = pymod(position, c->counter_modulus), f->has_counter = 1;
        f->has_base = 1;
    }
    if (l->has_counter) {
        long long counter = get_field(r->data, l->counter);
        if (f->has_counter) {
            long long delta = pymod(counter - f->counter + c->counter_half, c->counter_modulus) - c->counter_half;
            if (-c->counter_plausible < delta && delta < c->counter_plausible)
                f->position_counts += delta;
            else if (f->has_base)
                HAND(c);
        }
        f->counter = counter, f->has_counter = 1;
    }
    if (l->has_monitor)
        f->monitor_volts = (double)get_field(r->data, l->monitor) / 1000.0;
    if (l->per_sample)
        f->got_sample = 1;
    return 1;
}

static int send(CardLoop *c, int kind, const unsigned char *data, int len)
{
    if (!c->routed[kind] || c->n_out >= OUT_MAX || len > 8)
        return 0;
    struct out *o = &c->out[c->n_out++];
    o->kind = kind, o->len = len;
    memcpy(o->data, data, (size_t)len);
    return 1;
}

static PyObject *float_tuple(const double *v, long long n)
{
    PyObject *t = PyTuple_New(n);
    for (long long k = 0; t != NULL && k < n; k++) {
        PyObject *x = PyFloat_FromDouble(v[k]);
        if (x == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, k, x);
    }
    return t;
}

/* ---- the receive -------------------------------------------------------------------------------------------- */

/* The ring's records to the queue (lq_pull), those of this pull in RingPort._pull's lock-step order: by
 * instant here; two at one instant are the Python path's to order (its key ranks their senders): -1 */
static int pull(CardLoop *c)
{
    int first;
    if (lq_pull(api, c->base, c->index_slot, c->held_ns, &c->q, &first) < 0)
        return -1;
    struct hil_record *ready = c->q.ready;
    for (int i = first + 1; i < c->q.n_ready; i++) {
        struct hil_record r = ready[i];
        int j = i - 1;
        while (j >= first && ready[j].t > r.t) {
            ready[j + 1] = ready[j];
            j--;
        }
        ready[j + 1] = r;
    }
    for (int i = first + 1; i < c->q.n_ready; i++)
        if (ready[i].t == ready[i - 1].t)
            return -1;
    return 0;
}

/* recv_until(deadline) without taking: 1 with a record ready, 0 for none (the deadline came), -1 an exception,
 * -(10 + reason) to hand back */
static int out_frames(CardLoop *c, struct hil_frame *frames)
{
    for (int k = 0; k < c->n_out; k++) {
        frames[k] = c->route[c->out[k].kind];
        frames[k].data = c->out[k].data;
        frames[k].len = c->out[k].len;
        frames[k].dlc = c->out[k].len;
    }
    return c->n_out;
}

static int receive(CardLoop *c, PyObject *alive, double deadline)
{
    if (c->n_out) { /* paced: the last sample's frames go out now, before this wait looks at the ring */
        struct hil_frame frames[OUT_MAX];
        int written, status = lq_send_now(api, c->base, c->tid, c->index_slot, c->generation, frames,
                                          out_frames(c, frames), &c->held_ns, &written);
        if (written)
            c->n_out = 0;
        if (status != 0)
            return status < 0 ? -1 : -(10 + R_BLOCK);
    }
    if (c->q.next_ready < c->q.n_ready)
        return 1;
    if ((api->pending(c->base, c->index_slot) || lq_due_later(&c->q, c->held_ns)) && pull(c) < 0)
        return -(10 + R_BEFORE_SYNC);
    if (c->q.next_ready < c->q.n_ready)
        return 1;
    double now = (double)c->held_ns / 1e9;
    double timeout = deadline - now;
    if (!(timeout > 0.0))
        return 0;
    double ns = nearbyint(timeout * 1e9);
    int64_t wake = c->held_ns + (ns > 1.0 ? (int64_t)ns : 1);
    struct hil_frame frames[OUT_MAX];
    int written;
    int status = lq_wait(api, c->base, c->tid, c->index_slot, wake, &c->q, c->never, c->wakes_flag, c->generation,
                         frames, out_frames(c, frames), alive, &c->held_ns, &written);
    if (written)
        c->n_out = 0;
    if (status != 0)
        return status < 0 ? -1 : -(10 + R_BLOCK);
    if ((api->pending(c->base, c->index_slot) || lq_due_later(&c->q, c->held_ns)) && pull(c) < 0)
        return -(10 + R_BEFORE_SYNC);
    return c->q.next_ready < c->q.n_ready;
}

static int flag(PyObject *owner, const char *name)
{
    PyObject *v = PyObject_GetAttrString(owner, name);
    if (v == NULL)
        return -1;
    int r = PyObject_IsTrue(v);
    Py_DECREF(v);
    return r;
}

/* the model's SampleInputs (InputBuilder.build's) */
static PyObject *make_inputs(CardLoop *c, long long counter, const double *sp_pos, const double *sp_vel,
                             const double *acc, const double *jp, const double *jv, double position, double velocity)
{
    long long ix = c->index;
    if (c->axes == 1)
        return PyObject_CallFunction(c->inputs_type, "KddddddL", (unsigned long long)counter, c->period, sp_pos[0],
                                     sp_vel[0], acc[0], position, velocity, c->axis);
    PyObject *tjp = float_tuple(jp, c->axes), *tjv = float_tuple(jv, c->axes), *tsp = float_tuple(sp_pos, c->axes);
    PyObject *tsv = float_tuple(sp_vel, c->axes), *tacc = float_tuple(acc, c->axes);
    PyObject *inputs = (tjp && tjv && tsp && tsv && tacc)
                           ? PyObject_CallFunction(c->inputs_type, "KddddddLOOOOO", (unsigned long long)counter,
                                                   c->period, sp_pos[ix], sp_vel[ix], acc[ix], position, velocity,
                                                   c->axis, tjp, tjv, tsp, tsv, tacc)
                           : NULL;
    Py_XDECREF(tjp);
    Py_XDECREF(tjv);
    Py_XDECREF(tsp);
    Py_XDECREF(tsv);
    Py_XDECREF(tacc);
    return inputs;
}

/* ---- one sample ------------------------------------------------------------------------------------------ */

/* The steady sample from the SYNC at ready[s] (the feedback after it taken up to its per-sample TPDO at
 * ready[e]): 1 done, 0 the Python path's (nothing changed), -1 an exception. */
static int sample(CardLoop *c, int s, double *row)
{
    const struct hil_record *sync = &c->q.ready[s];
    double t_sync = (double)sync->t / 1e9;
    /* the feedback of this SYNC, on a copy */
    struct feedback f;
    get_feedback(c, &f);
    f.got_sample = 0;
    int e = -1;
    for (int i = s + 1; i < c->q.n_ready && e < 0; i++) {
        const struct hil_record *r = &c->q.ready[i];
        const struct layout *l = layout_of(c, r);
        if (l == NULL || !take(c, &f, l, r))
            HAND(c); /* another SYNC first, an EMCY, a heartbeat, a counter jump: the Python path's */
        if (f.got_sample && f.has_base)
            e = i;
    }
    if (e < 0)
        HAND(c); /* the feedback is not all here: the Python path waits for it */
    if (!f.enabled || f.faulted || !f.has_statusword)
        HAND(c);
    /* the reads (SampleReads.read): every record's copy checks */
    unsigned char copies[MAX_RECORDS][MAX_BODY];
    for (int k = 0; k < c->n_reads; k++)
        if (!read_record(c, c->read_a[k], c->read_size[k], copies[k]))
            HAND(c);
    const unsigned char *own = copies[c->own_record];
    long long servo = get_field(own, c->own_servo), reset = get_field(own, c->own_reset);
    long long mode = get_field(own, c->own_mode), algo = get_field(own, c->own_algo);
    long long feedforward = get_field(own, c->own_feedforward), setpoint = get_field(own, c->own_setpoint);
    if (servo != c->servo_on || reset != c->reset_seen || algo != c->algo_seen || algo == c->algo_stop ||
        mode < 0 || mode >= 63 || !((c->mode_mask >> mode) & 1))
        HAND(c);
    PyObject *image = PyObject_GetAttrString(c->slot, "pending"); /* an image waiting for the boundary */
    int pending = image == NULL ? -1 : image != Py_None;
    Py_XDECREF(image);
    int busy = c->service == Py_None ? 0 : flag(c->service, "active"), stopping = flag(c->card, "_stopping");
    if (pending < 0 || busy < 0 || stopping < 0)
        return -1;
    if (pending || busy || stopping)
        HAND(c);
    double woke = monotonic();
    /* the A/D, the inputs (InputBuilder.build) */
    long long fault = 0;
    int saturated;
    long long adc_code = volts_to_code(c, f.monitor_volts, &saturated);
    if (saturated || adc_code == c->code_min || adc_code == c->code_max)
        fault |= c->f_ad_range;
    long long sync_index = (long long)nearbyint(t_sync / c->period) & 0xFFFFFFFFLL;
    double volts_in = (double)adc_code * c->lsb;
    long long ix = c->index;
    double position = (double)f.position_counts / c->per_unit[ix];
    double velocity = volts_in / c->monitor_v_per_rpm * c->rad_s_per_rpm * c->ratio;
    double sp_pos[MAX_AXES], sp_vel[MAX_AXES], acc[MAX_AXES], jp[MAX_AXES], jv[MAX_AXES];
    for (long long n = 0; n < c->axes; n++) {
        sp_pos[n] = (double)get_field(copies[c->sp_record[n]], c->sp_pos[n]) / c->per_unit[n];
        sp_vel[n] = (double)get_field(copies[c->sp_record[n]], c->sp_vel[n]) / c->per_unit[n];
        acc[n] = c->has_prev_sp ? (sp_vel[n] - c->prev_sp_vel[n]) / c->period : 0.0;
        jp[n] = jv[n] = 0.0;
    }
    if (c->axes > 1) {
        for (int k = 0; k < c->n_others; k++) {
            const unsigned char *x = copies[c->other_record[k]];
            long long n = c->other_axis[k];
            double per = c->per_unit[n];
            if (get_field(x, c->x_sync[k]) == sync_index) {
                jp[n] = (double)get_field(x, c->x_prev_pos[k]) / per;
                jv[n] = (double)get_field(x, c->x_prev_vel[k]) / per;
            } else {
                jp[n] = (double)get_field(x, c->x_pos[k]) / per;
                jv[n] = (double)get_field(x, c->x_vel[k]) / per;
            }
        }
        jp[ix] = position, jv[ix] = velocity;
    }
    PyObject *out = NULL, *inputs = NULL;
    if (c->twin) { /* PidModel.step: its _step, then the base class's count of samples and overruns */
        double e = sp_pos[ix] - position, de = sp_vel[ix] - velocity;
        double i = c->pid_integral + c->pid_ki_t * e, ilim = c->pid_ilim;
        i = i > ilim ? ilim : i < -ilim ? -ilim : i;
        double u = c->pid_kp * e + c->pid_kd * de + i, umax = c->pid_umax;
        int sat = u > umax || u < -umax;
        if (sat)
            u = u > 0 ? umax : -umax;
        c->pid_integral = i;
        c->pid_samples += 1;
        if (c->pid_overrun)
            c->pid_overruns += 1;
        c->last_command = u; /* FirmwareSlot.run: a D/A model's command_volts */
        c->last_u = u, c->last_e = e, c->last_i = i, c->last_sat = sat;
        c->last_counter = c->sample_counter, c->last_position = position, c->last_velocity = velocity;
        for (long long n = 0; n < c->axes; n++)
            c->last_sp_pos[n] = sp_pos[n], c->last_sp_vel[n] = sp_vel[n], c->last_acc[n] = acc[n],
            c->last_jp[n] = jp[n], c->last_jv[n] = jv[n];
        c->last_twin_ran = 1;
    } else {
        inputs = make_inputs(c, c->sample_counter, sp_pos, sp_vel, acc, jp, jv, position, velocity);
        if (inputs == NULL)
            return -1;
        /* the model, under the card's lock as JointCard._run_model runs it */
        PyObject *locked = PyObject_CallNoArgs(c->lock_acquire);
        if (locked == NULL) {
            Py_DECREF(inputs);
            return -1;
        }
        Py_DECREF(locked);
        out = PyObject_CallOneArg(c->slot_run, inputs);
        PyObject *released = PyObject_CallNoArgs(c->lock_release);
        Py_XDECREF(released);
        if (out == NULL || released == NULL) {
            Py_XDECREF(out);
            Py_DECREF(inputs);
            return -1;
        }
        c->last_twin_ran = 0;
    }
    /* everything from here on is this sample's: the state moves */
    set_feedback(c, &f);
    c->q.next_ready = e + 1;
    c->last_sync = t_sync, c->last_sync_set = 1;
    for (long long n = 0; n < c->axes; n++)
        c->prev_sp_vel[n] = sp_vel[n];
    c->has_prev_sp = 1;
    c->adc_code = adc_code;
    int overrun;
    double command_volts = 0.0;
    if (c->twin) {
        overrun = (int)c->pid_overrun;
        command_volts = c->last_u;
        Py_CLEAR(c->last_inputs);
        Py_CLEAR(c->last_outputs);
    } else {
        overrun = flag(out, "overrun");
        if (c->uses_dac) {
            PyObject *v = PyObject_GetAttrString(out, "command_volts");
            command_volts = v == NULL ? -1.0 : PyFloat_AsDouble(v);
            Py_XDECREF(v);
        }
        Py_XSETREF(c->last_inputs, inputs);
        Py_XSETREF(c->last_outputs, out);
        if (overrun < 0 || PyErr_Occurred())
            return -1;
    }
    if (overrun) {
        fault |= c->f_overrun;
        c->model_overruns += 1;
        c->overrun_count += 1;
    }
    /* the D/A: the model's command plus the host's feedforward */
    double volts = command_volts;
    if ((c->feedforward_mask >> mode) & 1)
        volts += (double)feedforward * c->lsb;
    long long dac_code = volts_to_code(c, volts, &saturated);
    c->dac_code = dac_code;
    if (saturated)
        fault |= c->f_da_saturated;
    unsigned char frame[2] = {(unsigned char)dac_code, (unsigned char)((unsigned long long)dac_code >> 8)};
    if (!send(c, K_COMMAND, frame, 2)) {
        PyErr_SetString(PyExc_RuntimeError, "the card's loop has no route for RPDO1");
        return -1;
    }
    c->rpdos += 1;
    c->cw_age += 1; /* Handshake.due */
    if (!c->cw_has_sent || c->controlword_on != c->cw_sent || c->cw_age >= c->refresh_samples) {
        unsigned char cw[2] = {(unsigned char)c->controlword_on, (unsigned char)(c->controlword_on >> 8)};
        if (!send(c, K_CONTROL, cw, 2)) {
            PyErr_SetString(PyExc_RuntimeError, "the card's loop has no route for the controlword");
            return -1;
        }
        c->cw_sent = c->controlword_on, c->cw_has_sent = 1, c->cw_age = 0;
    }
    /* JointCard._publish */
    if (c->download_error)
        fault |= c->f_download;
    double now = (double)c->held_ns / 1e9;
    if (now - t_sync > c->period) {
        fault |= c->f_overrun;
        c->overrun_count += 1;
    }
    long long counter = c->sample_counter = (c->sample_counter + 1) & 0xFFFFFFFFLL;
    double vc = velocity * c->per_unit[ix];
    long long vel_counts = 0;
    if (isfinite(vc)) {
        double r = nearbyint(vc);
        vel_counts = r < (double)INT32_MIN ? INT32_MIN : r > (double)INT32_MAX ? INT32_MAX : (long long)r;
    }
    long long card_state = c->s_running;
    long long pos = f.position_counts;
    long long pos32 = pos < INT32_MIN ? INT32_MIN : pos > INT32_MAX ? INT32_MAX : pos;
    unsigned char *b = c->status.body;
    put_field(b, c->s_card_state, card_state);
    put_field(b, c->s_fault, fault);
    put_field(b, c->s_drive_state, f.statusword);
    put_field(b, c->s_position, pos32);
    put_field(b, c->s_velocity, vel_counts);
    put_field(b, c->s_dac, dac_code);
    put_field(b, c->s_adc, adc_code);
    put_field(b, c->s_encoder, pos & 0xFFFF);
    put_field(b, c->s_cycles, c->cycles < 0xFFFF ? c->cycles : 0xFFFF);
    put_field(b, c->s_counter, counter);
    put_field(b, c->s_overruns, c->overrun_count & 0xFFFFFFFFLL);
    put_field(b, c->s_heartbeat, counter & 0xFFFF);
    store_record(c, c->status.a, c->status.size, b, c->s_seq);
    b = c->exchange.body;
    put_field(b, c->e_prev_pos, get_field(b, c->e_pos));
    put_field(b, c->e_prev_vel, get_field(b, c->e_vel));
    put_field(b, c->e_counter, counter);
    put_field(b, c->e_sync, sync_index);
    put_field(b, c->e_pos, pos32);
    put_field(b, c->e_vel, vel_counts);
    put_field(b, c->e_card_state, card_state);
    store_record(c, c->exchange.a, c->exchange.size, b, c->s_seq);
    /* LogAppender.append */
    long long head = c->log_head;
    int full = ((head - c->log_tail) & 0xFFFFFFFFLL) >= c->log_capacity;
    if (full) {
        unsigned char host[MAX_BODY];
        int checked = 0;
        for (int tries = 0; tries < 32 && !checked; tries++) /* RecordView.read's retries */
            checked = read_record(c, c->host_a, c->host_size, host);
        if (!checked) {
            PyErr_SetString(PyExc_RuntimeError, "the log ring's host side does not check");
            return -1;
        }
        c->log_tail = get_field(host, c->h_tail);
        full = ((head - c->log_tail) & 0xFFFFFFFFLL) >= c->log_capacity;
    }
    b = c->log_card.body;
    if (full) {
        c->log_overruns = (c->log_overruns + 1) & 0xFFFFFFFFLL;
        put_field(b, c->c_head, head);
        put_field(b, c->c_overruns, c->log_overruns);
        store_record(c, c->log_card.a, c->log_card.size, b, c->s_seq);
        c->log_dropped += 1;
    } else {
        unsigned char *l = c->log_body;
        put_field(l, c->l_index, head);
        put_field(l, c->l_counter, counter);
        put_field(l, c->l_pos, pos32);
        put_field(l, c->l_setpoint, setpoint);
        put_field(l, c->l_vel, vel_counts);
        put_field(l, c->l_dac, dac_code);
        put_field(l, c->l_adc, adc_code);
        store_record(c, c->log_a0 + (head % c->log_capacity) * c->log_stride, c->log_size, l, c->s_seq);
        c->log_head = head = (head + 1) & 0xFFFFFFFFLL;
        put_field(b, c->c_head, head);
        store_record(c, c->log_card.a, c->log_card.size, b, c->s_seq);
    }
    if (c->has_heartbeat && c->heartbeat_every && counter % c->heartbeat_every == 0) {
        unsigned char hb = (unsigned char)c->heartbeat_byte;
        if (!send(c, K_HEARTBEAT, &hb, 1)) {
            PyErr_SetString(PyExc_RuntimeError, "the card's loop has no route for the heartbeat");
            return -1;
        }
    }
    double done = monotonic();
    double spent = done - woke;
    c->samples += 1;
    c->compute_s += spent;
    if (spent > c->compute_max_s)
        c->compute_max_s = spent;
    row[0] = t_sync, row[1] = spent, row[2] = done;
    return 1;
}

static PyObject *CardLoop_samples(CardLoop *self, double until, PyObject *alive);

/* run(until_s, alive, generation) -> reason */
static PyObject *CardLoop_run(CardLoop *self, PyObject *const *args, Py_ssize_t nargs)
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
    if (!self->last_sync_set) {
        PyErr_SetString(PyExc_ValueError, "the card's loop starts after a sample of the Python path");
        return NULL;
    }
    if (PyObject_GetBuffer(self->memory_object, &self->memory, PyBUF_WRITABLE) < 0)
        return NULL;
    if (self->memory.len != self->memory_len) {
        PyBuffer_Release(&self->memory);
        return PyErr_Format(PyExc_ValueError, "the memory changed size");
    }
    self->has_memory = 1;
    PyObject *result = CardLoop_samples(self, until, alive);
    PyBuffer_Release(&self->memory);
    self->has_memory = 0;
    return result;
}

static PyObject *CardLoop_samples(CardLoop *self, double until, PyObject *alive)
{
    self->n_rows = 0;
    lq_clear(&self->q);
    int reason = R_BATCH;
    while (self->n_rows < BATCH) {
        double base = (double)self->held_ns / 1e9;
        if (base >= until) {
            reason = R_UNTIL;
            break;
        }
        /* JointCard._consume_sync */
        double give_up = base + self->sync_timeout;
        double due = self->last_sync + self->period + self->feedback_timeout;
        double look = base >= due ? base : due;
        int s = -1;
        while (s < 0) {
            int stopping = flag(self->card, "_stopping");
            if (stopping < 0)
                return NULL;
            if (stopping) {
                reason = R_STOPPED;
                goto done;
            }
            int got = receive(self, alive, look <= give_up ? look : give_up);
            if (got == -1)
                return NULL;
            if (got < -1) {
                reason = -got - 10;
                self->resume_look = look, self->resume_give_up = give_up;
                goto done;
            }
            if (!got) {
                if ((double)self->held_ns / 1e9 >= give_up) {
                    reason = R_SYNC_LOST;
                    goto done;
                }
                look += self->period;
                continue;
            }
            /* the frames before SYNC, as JointCard._handle takes them */
            while (self->q.next_ready < self->q.n_ready) {
                const struct hil_record *r = &self->q.ready[self->q.next_ready];
                if (is_sync(self, r)) {
                    s = self->q.next_ready;
                    break;
                }
                const struct layout *l = layout_of(self, r);
                struct feedback f;
                get_feedback(self, &f);
                if (l == NULL || !take(self, &f, l, r)) {
                    self->why_line = __LINE__;
                    reason = R_BEFORE_SYNC;
                    self->resume_look = look, self->resume_give_up = give_up;
                    goto done;
                }
                set_feedback(self, &f);
                self->q.next_ready++;
            }
        }
        double *row = self->rows[self->n_rows];
        int r = sample(self, s, row);
        if (r < 0)
            return NULL;
        if (r == 0) {
            self->sync_rec = self->q.ready[s];
            self->q.next_ready = s + 1;
            reason = R_AFTER_SYNC;
            break;
        }
        self->rows_late[self->n_rows] = (double)self->held_ns / 1e9 - row[0] > self->late_after;
        self->n_rows += 1;
    }
done:
    return PyLong_FromLong(reason);
}

/* ---- what the Python side reads and sets ----------------------------------------------------------------- */

/* held() -> (due records in order, later records): what run() pulled and did not take */
static PyObject *CardLoop_held(CardLoop *self, PyObject *unused) { return lq_held(&self->q); }

/* the SYNC record of a sample handed back after SYNC (R_AFTER_SYNC) */
static PyObject *CardLoop_sync_record(CardLoop *self, PyObject *unused) { return lq_record(&self->sync_rec); }

/* take_outbox() -> [(kind, data), ...]: the frames of this instant not yet written */
static PyObject *CardLoop_take_outbox(CardLoop *self, PyObject *unused)
{
    PyObject *list = PyList_New(0);
    for (int k = 0; list != NULL && k < self->n_out; k++) {
        PyObject *item = Py_BuildValue("(iy#)", self->out[k].kind, (const char *)self->out[k].data,
                                       (Py_ssize_t)self->out[k].len);
        if (item == NULL || PyList_Append(list, item) < 0) {
            Py_XDECREF(item);
            Py_DECREF(list);
            return NULL;
        }
        Py_DECREF(item);
    }
    self->n_out = 0;
    return list;
}

/* route(kind, targets or None, arb, flags) */
static PyObject *CardLoop_route(CardLoop *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (lq_route(api, args, nargs, K_COUNT, self->can_gseg, self->route, self->routed) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static int parse_field(PyObject *t, struct field *out)
{
    if (!PyArg_ParseTuple(t, "iip", &out->offset, &out->size, &out->is_signed))
        return -1;
    if (out->offset < 0 || out->size < 1 || out->size > 8 || out->offset + out->size > MAX_BODY) {
        PyErr_SetString(PyExc_ValueError, "a field is (offset >= 0, size 1..8, signed) inside a record");
        return -1;
    }
    return 0;
}

/* fields(name, (offset, size, signed)) for each of the loop's fields, by the member names below */
static struct field *field_by_name(CardLoop *c, const char *name, int k)
{
    struct {
        const char *name;
        struct field *f;
        int array;
    } table[] = {
        {"own_servo", &c->own_servo, 0}, {"own_reset", &c->own_reset, 0}, {"own_mode", &c->own_mode, 0},
        {"own_algo", &c->own_algo, 0}, {"own_feedforward", &c->own_feedforward, 0},
        {"own_setpoint", &c->own_setpoint, 0}, {"sp_pos", c->sp_pos, 1}, {"sp_vel", c->sp_vel, 1},
        {"x_sync", c->x_sync, 1}, {"x_prev_pos", c->x_prev_pos, 1}, {"x_prev_vel", c->x_prev_vel, 1},
        {"x_pos", c->x_pos, 1}, {"x_vel", c->x_vel, 1}, {"s_seq", &c->s_seq, 0},
        {"s_card_state", &c->s_card_state, 0}, {"s_fault", &c->s_fault, 0}, {"s_drive_state", &c->s_drive_state, 0},
        {"s_position", &c->s_position, 0}, {"s_velocity", &c->s_velocity, 0}, {"s_dac", &c->s_dac, 0},
        {"s_adc", &c->s_adc, 0}, {"s_encoder", &c->s_encoder, 0}, {"s_cycles", &c->s_cycles, 0},
        {"s_counter", &c->s_counter, 0}, {"s_overruns", &c->s_overruns, 0}, {"s_heartbeat", &c->s_heartbeat, 0},
        {"e_counter", &c->e_counter, 0}, {"e_sync", &c->e_sync, 0}, {"e_pos", &c->e_pos, 0},
        {"e_vel", &c->e_vel, 0}, {"e_prev_pos", &c->e_prev_pos, 0}, {"e_prev_vel", &c->e_prev_vel, 0},
        {"e_card_state", &c->e_card_state, 0}, {"l_index", &c->l_index, 0}, {"l_counter", &c->l_counter, 0},
        {"l_pos", &c->l_pos, 0}, {"l_setpoint", &c->l_setpoint, 0}, {"l_vel", &c->l_vel, 0},
        {"l_dac", &c->l_dac, 0}, {"l_adc", &c->l_adc, 0}, {"c_head", &c->c_head, 0},
        {"c_overruns", &c->c_overruns, 0}, {"h_tail", &c->h_tail, 0},
    };
    for (size_t i = 0; i < sizeof table / sizeof table[0]; i++)
        if (strcmp(table[i].name, name) == 0) {
            if (table[i].array ? (k < 0 || k >= MAX_AXES) : k != 0)
                return NULL;
            return table[i].f + k;
        }
    return NULL;
}

/* field(name, k, (offset, size, signed)): the loop's field ``name`` (k: which axis or neighbour, else 0) */
static PyObject *CardLoop_field(CardLoop *self, PyObject *args)
{
    const char *name;
    int k;
    PyObject *spec;
    if (!PyArg_ParseTuple(args, "siO", &name, &k, &spec))
        return NULL;
    struct field *f = field_by_name(self, name, k);
    if (f == NULL)
        return PyErr_Format(PyExc_ValueError, "no field %s[%d]", name, k);
    if (parse_field(spec, f) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* reads(((offset, size), ...)): the records read each sample, in order (their copies' indices below) */
static PyObject *CardLoop_reads(CardLoop *self, PyObject *arg)
{
    PyObject *fast = PySequence_Fast(arg, "reads: a sequence of (offset, size)");
    if (fast == NULL)
        return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
    if (n > MAX_RECORDS) {
        Py_DECREF(fast);
        return PyErr_Format(PyExc_ValueError, "at most %d records", MAX_RECORDS);
    }
    for (Py_ssize_t k = 0; k < n; k++) {
        Py_ssize_t a, size;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(fast, k), "nn", &a, &size) || !in_memory(self, a, size)) {
            Py_DECREF(fast);
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "a record outside the memory");
            return NULL;
        }
        self->read_a[k] = a, self->read_size[k] = size;
    }
    self->n_reads = (int)n;
    Py_DECREF(fast);
    Py_RETURN_NONE;
}

/* record(name, offset, size, body or None): a record the loop writes (status, exchange, log_card), its body
 * now; or, with name "log", the ring's first entry's offset, stride and size and an entry's body */
static PyObject *CardLoop_record(CardLoop *self, PyObject *args)
{
    const char *name;
    Py_ssize_t a, size, stride = 0;
    Py_buffer body;
    if (!PyArg_ParseTuple(args, "snny*|n", &name, &a, &size, &body, &stride))
        return NULL;
    PyObject *result = NULL;
    if (!in_memory(self, a, size) || body.len != size) {
        PyErr_SetString(PyExc_ValueError, "a record outside the memory, or a body of another size");
        goto end;
    }
    if (strcmp(name, "log") == 0) {
        self->log_a0 = a, self->log_size = size, self->log_stride = stride;
        memcpy(self->log_body, body.buf, (size_t)size);
    } else if (strcmp(name, "host") == 0) {
        self->host_a = a, self->host_size = size;
    } else {
        struct record *r = strcmp(name, "status") == 0     ? &self->status
                           : strcmp(name, "exchange") == 0 ? &self->exchange
                           : strcmp(name, "log_card") == 0 ? &self->log_card
                                                           : NULL;
        if (r == NULL) {
            PyErr_Format(PyExc_ValueError, "no record %s", name);
            goto end;
        }
        r->a = a, r->size = size;
        memcpy(r->body, body.buf, (size_t)size);
    }
    result = Py_NewRef(Py_None);
end:
    PyBuffer_Release(&body);
    return result;
}

/* body(name) -> the body of a record the loop writes, as it last stored it */
static PyObject *CardLoop_body(CardLoop *self, PyObject *arg)
{
    const char *name = PyUnicode_AsUTF8(arg);
    if (name == NULL)
        return NULL;
    if (strcmp(name, "status") == 0)
        return PyBytes_FromStringAndSize((const char *)self->status.body, self->status.size);
    if (strcmp(name, "exchange") == 0)
        return PyBytes_FromStringAndSize((const char *)self->exchange.body, self->exchange.size);
    if (strcmp(name, "log_card") == 0)
        return PyBytes_FromStringAndSize((const char *)self->log_card.body, self->log_card.size);
    if (strcmp(name, "log") == 0)
        return PyBytes_FromStringAndSize((const char *)self->log_body, self->log_size);
    return PyErr_Format(PyExc_ValueError, "no record %s", name);
}

/* layout(k, cob, length, per_sample, statusword, position, counter, monitor): feedback layout k, each field
 * (offset, size, signed) or None */
static PyObject *CardLoop_layout(CardLoop *self, PyObject *args)
{
    int k;
    long long cob, length;
    int per_sample;
    PyObject *fs[4];
    if (!PyArg_ParseTuple(args, "iLLpOOOO", &k, &cob, &length, &per_sample, &fs[0], &fs[1], &fs[2], &fs[3]))
        return NULL;
    if (k < 0 || k >= MAX_LAYOUTS)
        return PyErr_Format(PyExc_ValueError, "at most %d layouts", MAX_LAYOUTS);
    struct layout *l = &self->layouts[k];
    memset(l, 0, sizeof *l);
    l->cob = cob, l->length = length, l->per_sample = per_sample;
    int *has[4] = {&l->has_sw, &l->has_position, &l->has_counter, &l->has_monitor};
    struct field *f[4] = {&l->sw, &l->position, &l->counter, &l->monitor};
    for (int i = 0; i < 4; i++) {
        *has[i] = fs[i] != Py_None;
        if (*has[i] && parse_field(fs[i], f[i]) < 0)
            return NULL;
        if (*has[i] && f[i]->offset + f[i]->size > 64)
            return PyErr_Format(PyExc_ValueError, "a TPDO field beyond 64 bytes");
    }
    if (k >= self->n_layouts)
        self->n_layouts = k + 1;
    Py_RETURN_NONE;
}

/* states(((mask, pattern, flags), ...)): the CiA 402 states in protocol.py's order, flags 1 enabled, 2 fault */
static PyObject *CardLoop_states(CardLoop *self, PyObject *arg)
{
    PyObject *fast = PySequence_Fast(arg, "states: a sequence of (mask, pattern, flags)");
    if (fast == NULL)
        return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
    if (n > MAX_STATES) {
        Py_DECREF(fast);
        return PyErr_Format(PyExc_ValueError, "at most %d states", MAX_STATES);
    }
    for (Py_ssize_t k = 0; k < n; k++)
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(fast, k), "LLL", &self->st_mask[k], &self->st_pattern[k],
                              &self->st_flags[k])) {
            Py_DECREF(fast);
            return NULL;
        }
    self->n_states = (int)n;
    Py_DECREF(fast);
    Py_RETURN_NONE;
}

/* a per-axis array member: array(name) -> tuple, array(name, tuple) sets it */
static PyObject *CardLoop_array(CardLoop *self, PyObject *args)
{
    const char *name;
    PyObject *value = NULL;
    if (!PyArg_ParseTuple(args, "s|O", &name, &value))
        return NULL;
    double *d = strcmp(name, "per_unit") == 0 ? self->per_unit : strcmp(name, "prev_sp_vel") == 0 ? self->prev_sp_vel : NULL;
    int *records = strcmp(name, "sp_record") == 0 ? self->sp_record : strcmp(name, "other_record") == 0 ? self->other_record : NULL;
    long long *ints = strcmp(name, "other_axis") == 0 ? self->other_axis : NULL;
    if (d == NULL && records == NULL && ints == NULL)
        return PyErr_Format(PyExc_ValueError, "no array %s", name);
    if (value == NULL) {
        PyObject *t = PyTuple_New(MAX_AXES);
        for (int k = 0; t != NULL && k < MAX_AXES; k++) {
            PyObject *x = d ? PyFloat_FromDouble(d[k]) : PyLong_FromLongLong(records ? records[k] : ints[k]);
            if (x == NULL) {
                Py_DECREF(t);
                return NULL;
            }
            PyTuple_SET_ITEM(t, k, x);
        }
        return t;
    }
    PyObject *fast = PySequence_Fast(value, "an array: a sequence");
    if (fast == NULL)
        return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
    for (Py_ssize_t k = 0; k < n && k < MAX_AXES; k++) {
        PyObject *x = PySequence_Fast_GET_ITEM(fast, k);
        if (d)
            d[k] = PyFloat_AsDouble(x);
        else if (records) {
            long v = PyLong_AsLong(x);
            records[k] = (v < 0 || v >= MAX_RECORDS) ? 0 : (int)v;
            if (v < 0 || v >= MAX_RECORDS)
                PyErr_SetString(PyExc_ValueError, "a record index out of range");
        } else
            ints[k] = PyLong_AsLongLong(x);
    }
    Py_DECREF(fast);
    if (n > MAX_AXES)
        PyErr_Format(PyExc_ValueError, "at most %d axes", MAX_AXES);
    if (PyErr_Occurred())
        return NULL;
    Py_RETURN_NONE;
}

static PyObject *CardLoop_rows(CardLoop *self, PyObject *unused)
{
    return lq_rows(self->rows, self->rows_late, self->n_rows);
}

/* the last sample's inputs and outputs (JointCard.last_inputs, last_outputs), taken */
static PyObject *CardLoop_take_last(CardLoop *self, PyObject *unused)
{
    if (self->last_twin_ran) { /* the twin ran last: its inputs built now, its outputs by the Python side */
        PyObject *inputs = make_inputs(self, self->last_counter, self->last_sp_pos, self->last_sp_vel, self->last_acc,
                                       self->last_jp, self->last_jv, self->last_position, self->last_velocity);
        if (inputs == NULL)
            return NULL;
        self->last_twin_ran = 0;
        return Py_BuildValue("(N(dOdd))", inputs, self->last_u, self->last_sat ? Py_True : Py_False, self->last_e,
                             self->last_i);
    }
    PyObject *r = Py_BuildValue("(OO)", self->last_inputs ? self->last_inputs : Py_None,
                                self->last_outputs ? self->last_outputs : Py_None);
    Py_CLEAR(self->last_inputs);
    Py_CLEAR(self->last_outputs);
    return r;
}

#define M(name, type) {#name, type, offsetof(CardLoop, name), 0, NULL}
static PyMemberDef CardLoop_members[] = {
    M(held_ns, T_LONGLONG), M(wakes_flag, T_LONGLONG), M(reject_flags, T_LONGLONG), M(can_gseg, T_LONG),
    M(axes, T_LONGLONG), M(index, T_LONGLONG), M(axis, T_LONGLONG), M(own_record, T_INT), M(n_others, T_INT),
    M(log_capacity, T_LONGLONG), M(period, T_DOUBLE), M(feedback_timeout, T_DOUBLE), M(sync_timeout, T_DOUBLE),
    M(lsb, T_DOUBLE), M(adc_low, T_DOUBLE), M(v_max, T_DOUBLE), M(monitor_v_per_rpm, T_DOUBLE),
    M(rad_s_per_rpm, T_DOUBLE), M(ratio, T_DOUBLE), M(code_min, T_LONGLONG), M(code_max, T_LONGLONG),
    M(counter_modulus, T_LONGLONG), M(counter_half, T_LONGLONG), M(counter_plausible, T_LONGLONG),
    M(sync_cob, T_LONGLONG), M(servo_on, T_LONGLONG), M(mode_mask, T_LONGLONG), M(feedforward_mask, T_LONGLONG),
    M(algo_seen, T_LONGLONG), M(algo_stop, T_LONGLONG), M(reset_seen, T_LONGLONG), M(uses_dac, T_LONGLONG),
    M(cycles, T_LONGLONG), M(controlword_on, T_LONGLONG), M(refresh_samples, T_LONGLONG),
    M(heartbeat_every, T_LONGLONG), M(has_heartbeat, T_LONGLONG), M(heartbeat_byte, T_LONGLONG), M(f_can, T_LONGLONG), M(f_ad_range, T_LONGLONG),
    M(f_overrun, T_LONGLONG), M(f_da_saturated, T_LONGLONG), M(f_download, T_LONGLONG),
    M(download_error, T_LONGLONG), M(s_running, T_LONGLONG), M(s_downloading, T_LONGLONG),
    M(statusword, T_LONGLONG), M(has_statusword, T_LONGLONG), M(enabled, T_LONGLONG), M(faulted, T_LONGLONG),
    M(position_counts, T_LONGLONG), M(has_base, T_LONGLONG), M(counter, T_LONGLONG), M(has_counter, T_LONGLONG),
    M(got_sample, T_LONGLONG), M(last_sync_set, T_LONGLONG), M(sample_counter, T_LONGLONG),
    M(overrun_count, T_LONGLONG), M(has_prev_sp, T_LONGLONG), M(cw_sent, T_LONGLONG), M(cw_has_sent, T_LONGLONG),
    M(cw_age, T_LONGLONG), M(adc_code, T_LONGLONG), M(dac_code, T_LONGLONG), M(log_head, T_LONGLONG),
    M(log_overruns, T_LONGLONG), M(log_tail, T_LONGLONG), M(monitor_volts, T_DOUBLE), M(last_sync, T_DOUBLE),
    M(samples, T_LONGLONG), M(rpdos, T_LONGLONG), M(log_dropped, T_LONGLONG), M(model_overruns, T_LONGLONG),
    M(feedback_missing, T_LONGLONG), M(compute_s, T_DOUBLE), M(compute_max_s, T_DOUBLE), M(resume_look, T_DOUBLE),
    M(resume_give_up, T_DOUBLE), M(why_line, T_LONGLONG), M(late_after, T_DOUBLE),
    M(twin, T_LONGLONG), M(pid_overrun, T_LONGLONG), M(pid_samples, T_LONGLONG), M(pid_overruns, T_LONGLONG),
    M(pid_kp, T_DOUBLE), M(pid_kd, T_DOUBLE), M(pid_ki_t, T_DOUBLE), M(pid_ilim, T_DOUBLE), M(pid_umax, T_DOUBLE),
    M(pid_integral, T_DOUBLE), M(last_command, T_DOUBLE),
    {NULL}};

static PyMethodDef CardLoop_methods[] = {
    {"run", (PyCFunction)(void (*)(void))CardLoop_run, METH_FASTCALL, "samples until a batch, until_s or a hand-over"},
    {"held", (PyCFunction)CardLoop_held, METH_NOARGS, "the records pulled and not taken"},
    {"sync_record", (PyCFunction)CardLoop_sync_record, METH_NOARGS, "the SYNC of a sample handed back after it"},
    {"take_outbox", (PyCFunction)CardLoop_take_outbox, METH_NOARGS, "the frames not yet written"},
    {"route", (PyCFunction)(void (*)(void))CardLoop_route, METH_FASTCALL, "a frame kind's route"},
    {"field", (PyCFunction)CardLoop_field, METH_VARARGS, "a field's place"},
    {"reads", (PyCFunction)CardLoop_reads, METH_O, "the records read each sample"},
    {"record", (PyCFunction)CardLoop_record, METH_VARARGS, "a record the loop writes"},
    {"body", (PyCFunction)CardLoop_body, METH_O, "a written record's body"},
    {"layout", (PyCFunction)CardLoop_layout, METH_VARARGS, "a feedback layout"},
    {"states", (PyCFunction)CardLoop_states, METH_O, "the CiA 402 states"},
    {"array", (PyCFunction)CardLoop_array, METH_VARARGS, "a per-axis array, read or set"},
    {"rows", (PyCFunction)CardLoop_rows, METH_NOARGS, "the loop figures of the last run()"},
    {"take_last", (PyCFunction)CardLoop_take_last, METH_NOARGS, "the last sample's inputs and outputs"},
    {NULL}};

static PyTypeObject CardLoopType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "hil.joint_card._loop.CardLoop",
    .tp_basicsize = sizeof(CardLoop),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_doc = "JointCard's steady-state samples, compiled (hil/joint_card/compiled.py drives it)",
    .tp_traverse = (traverseproc)CardLoop_traverse,
    .tp_clear = (inquiry)CardLoop_clear,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)CardLoop_init,
    .tp_dealloc = (destructor)CardLoop_dealloc,
    .tp_methods = CardLoop_methods,
    .tp_members = CardLoop_members,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "hil.joint_card._loop",
                                    "The joint card's steady-state loop, compiled", -1, NULL};

PyMODINIT_FUNC PyInit__loop(void)
{
    if (PyType_Ready(&CardLoopType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    if (PyModule_AddObjectRef(m, "CardLoop", (PyObject *)&CardLoopType) < 0 ||
        PyModule_AddIntConstant(m, "R_BATCH", R_BATCH) < 0 || PyModule_AddIntConstant(m, "R_UNTIL", R_UNTIL) < 0 ||
        PyModule_AddIntConstant(m, "R_BEFORE_SYNC", R_BEFORE_SYNC) < 0 ||
        PyModule_AddIntConstant(m, "R_AFTER_SYNC", R_AFTER_SYNC) < 0 ||
        PyModule_AddIntConstant(m, "R_SYNC_LOST", R_SYNC_LOST) < 0 || PyModule_AddIntConstant(m, "R_BLOCK", R_BLOCK) < 0 ||
        PyModule_AddIntConstant(m, "R_STOPPED", R_STOPPED) < 0 || PyModule_AddIntConstant(m, "MAX_AXES", MAX_AXES) < 0 ||
        PyModule_AddIntConstant(m, "MAX_BODY", MAX_BODY) < 0 || PyModule_AddIntConstant(m, "K_COMMAND", K_COMMAND) < 0 ||
        PyModule_AddIntConstant(m, "K_CONTROL", K_CONTROL) < 0 ||
        PyModule_AddIntConstant(m, "K_HEARTBEAT", K_HEARTBEAT) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
