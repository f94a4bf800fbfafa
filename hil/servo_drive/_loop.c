/* The servo drive's steady state compiled: ServoDrive._step (hil/servo_drive/drive.py) with the node's frame
 * handling and timers (hil/canopen/node.py) and one SYNC of DriveNode (hil/servo_drive/node.py, amplifier.py),
 * many steps per call, on hil._native's C API (hil/_native_api.h). The Python side (hil/servo_drive/compiled.py,
 * CompiledDriveLoop) runs it only where it holds (operation enabled in an analog mode, no alarm, no SDO
 * transfer, ...) and sets every constant and the state before each call from the Python objects.
 *
 * A step is done on a copy of the state and kept only when the whole of it was the steady state's: a frame
 * the loop does not handle, an alarm found, a timer that is the Python path's, hands the step, with its frames
 * untouched, to the Python path, which then does it from the same state. So every frame, value and instant
 * is the Python path's, bit for bit (the doubles too: built with -ffp-contract=off).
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

/* Why run() returned (hil/servo_drive/compiled.py names them) */
enum { R_BATCH = 0, R_UNTIL = 1, R_STEP = 2, R_BLOCK = 3 };

#define BATCH 256 /* SYNCs per call at most: the loop figures and the state go to Python after each call */
#define MAX_STEPS 1024 /* steps per call at most (timer steps between SYNCs count too) */
#define MAX_TPDO 8
#define MAX_LIVE 8
#define OUT_MAX 32
#define DATA_MAX 8

/* the objects the steady state changes; every other mapped object keeps its value while the loop runs */
enum { V_POSITION, V_ENCODER, V_VELOCITY, V_SPEED_MONITOR, V_TORQUE, V_CURRENT, V_CURRENT_MONITOR, V_STATUSWORD,
       V_ANALOG, V_COUNT };
/* the frames the loop sends: the torque to the plant, the heartbeat, TPDO n (K_TPDO + n) */
enum { K_TORQUE = 0, K_HEARTBEAT = 1, K_TPDO = 2, K_COUNT = K_TPDO + MAX_TPDO };

struct tpdo_conf {
    int valid, trans_type, nbytes, nlive;
    double event_timer_s, inhibit_s; /* event_timer / 1000.0, inhibit_time * INHIBIT_UNIT */
    int has_event_timer, has_inhibit;
    unsigned char template_[DATA_MAX]; /* the packed data of the store's values: the constant fields */
    int live_off[MAX_LIVE], live_size[MAX_LIVE], live_signed[MAX_LIVE], live_slot[MAX_LIVE];
};

struct tpdo_state {
    long long sync_count, pending, has_last;
    double next_event, inhibit_until;
    unsigned char last[DATA_MAX];
};

struct out {
    int kind, len;
    unsigned char data[DATA_MAX];
};

/* everything a step changes */
struct dstate {
    long long v[V_COUNT];
    /* Amplifier */
    double current, current_command, speed_command, integral, velocity_rpm, last_angle;
    long long limited, following_count;
    /* ShaftLink */
    long long link_frames, link_frames_seen, link_quiet, has_latest;
    double latest_angle, latest_velocity;
    /* DriveNode / CanopenSlave */
    long long syncs_since_command, has_last_sync, dynamic_bits, has_latched, latched;
    double last_sync, rpdo_deadline, next_heartbeat;
    long long c_frames, c_syncs, c_rpdos, c_tpdos, c_dac_clamped;
    struct tpdo_state t[MAX_TPDO];
    int n_out;
    struct out out[OUT_MAX];
};

typedef struct {
    PyObject_HEAD
    PyObject *drive; /* during run(): the drive, its _stopped flag (ServoDrive.stop) read before each wait */
    char *base;
    long index_slot;
    uint32_t tid;
    int64_t never;
    uint32_t generation;
    int64_t held_ns;
    /* record flags: a waking frame; those of a CANopen frame the loop does not take (extended, remote, error,
     * FD) and of a shaft frame (an FD frame: extended, remote, error) */
    long long wakes_flag, reject_flags, shaft_reject_flags;
    long mech_gseg, can_gseg;
    long long sync_cob, rpdo_cob, shaft_id, nmt_byte;
    struct hil_frame route[K_COUNT];
    int routed[K_COUNT];
    struct tpdo_conf tc[MAX_TPDO];
    /* constants of the batch (the Python objects' values when it began) */
    double slice, time_eps, lsb, analog_scale, sync_loss_span, other_due, heartbeat_period, rpdo_event_s;
    double dt, alpha, counts_per_rev, shaft_lost_syncs, position_shift, two_pi, rpm_per_rad_s;
    double max_speed, speed_kp, speed_ki, peak_current, overcurrent_threshold, overspeed_threshold;
    double following_error_threshold, following_error_time, torque_constant, rated_current, speed_monitor_scale;
    double warning_fraction, torque_reached_fraction, velocity_window, late_after;
    long long speed_target_mode, speed_mode, command_timeout, sync_loss_rule, base_word, main_power;
    long long code_min, code_max, monitor_max, counter_modulus, sw_internal_limit, sw_warning, sw_target_reached;
    long long rpdo_size;
    struct dstate st;
    struct lq q; /* records pulled and not taken (handed to the Python path with held()) */
    long long why_line;
    long long steps, handed; /* steps the loop did, steps it handed over (its figures) */
    int n_rows;
    double rows[BATCH][3];
    long long rows_late[BATCH];
} DriveLoop;

static double monotonic(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static void DriveLoop_dealloc(DriveLoop *self) { Py_TYPE(self)->tp_free((PyObject *)self); }

static int DriveLoop_init(DriveLoop *self, PyObject *args, PyObject *kw)
{
    static char *names[] = {"base", "index", "tid", "never", NULL};
    unsigned long long base;
    unsigned long tid;
    long long never;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "KlkL", names, &base, &self->index_slot, &tid, &never))
        return -1;
    self->base = (char *)(uintptr_t)base;
    self->tid = (uint32_t)tid;
    self->never = never;
    memset(self->route, 0, sizeof self->route);
    memset(self->routed, 0, sizeof self->routed);
    memset(self->tc, 0, sizeof self->tc);
    memset(&self->st, 0, sizeof self->st);
    if (api == NULL && (api = hil_native_api_import()) == NULL)
        return -1;
    return 0;
}

/* ---- one step's pieces -------------------------------------------------------------------------------- */

/* a step handed to the Python path: where (a line of this file, the loop's why_line) */
#define HAND(d)                    \
    do {                           \
        (d)->why_line = __LINE__; \
        return 0;                  \
    } while (0)

static long long clamp_ll(long long v, long long lo, long long hi) { return v > hi ? hi : v < lo ? lo : v; }

/* Python's round() to an int of a double that fits (0: it does not: the step is the Python path's) */
static int round_ll(double x, long long *out)
{
    if (!(fabs(x) < 4e18))
        return 0;
    *out = (long long)nearbyint(x);
    return 1;
}

static int send(DriveLoop *d, struct dstate *s, int kind, const unsigned char *data, int len)
{
    if (!d->routed[kind] || s->n_out >= OUT_MAX || len > DATA_MAX)
        HAND(d);
    struct out *o = &s->out[s->n_out++];
    o->kind = kind, o->len = len;
    memcpy(o->data, data, (size_t)len);
    return 1;
}

/* PdoChannel.pack_values: the template with the live fields; 0 where struct.pack would raise */
static int pack_tpdo(DriveLoop *d, struct dstate *s, int n, unsigned char *data)
{
    const struct tpdo_conf *c = &d->tc[n];
    memcpy(data, c->template_, DATA_MAX);
    for (int k = 0; k < c->nlive; k++) {
        long long v = s->v[c->live_slot[k]];
        int bits = 8 * c->live_size[k];
        if (c->live_signed[k]) {
            long long lo = -(1LL << (bits - 1)), hi = (1LL << (bits - 1)) - 1;
            if (bits < 64 && (v < lo || v > hi))
                HAND(d);
        } else if (v < 0 || (bits < 64 && v > (1LL << bits) - 1)) {
            HAND(d);
        }
        unsigned long long u = (unsigned long long)v;
        for (int b = 0; b < c->live_size[k]; b++)
            data[c->live_off[k] + b] = (unsigned char)(u >> (8 * b));
    }
    return 1;
}

/* CanopenSlave._send_tpdo (data NULL: packed now) */
static int send_tpdo(DriveLoop *d, struct dstate *s, int n, const unsigned char *data, double now)
{
    const struct tpdo_conf *c = &d->tc[n];
    struct tpdo_state *t = &s->t[n];
    unsigned char packed[DATA_MAX];
    if (data == NULL) {
        if (!pack_tpdo(d, s, n, packed))
            HAND(d);
        data = packed;
    }
    memcpy(t->last, data, DATA_MAX);
    t->has_last = 1;
    if (c->has_event_timer)
        t->next_event = now + c->event_timer_s;
    if (c->has_inhibit)
        t->inhibit_until = now + c->inhibit_s;
    s->c_tpdos += 1;
    return send(d, s, K_TPDO + n, data, c->nbytes);
}

/* CanopenSlave._service_events */
static int service_events(DriveLoop *d, struct dstate *s, double now)
{
    for (int n = 0; n < MAX_TPDO; n++) {
        const struct tpdo_conf *c = &d->tc[n];
        if (!c->valid || (c->trans_type != 254 && c->trans_type != 255))
            continue;
        struct tpdo_state *t = &s->t[n];
        unsigned char data[DATA_MAX];
        int have = 0, due = 0;
        if (c->trans_type == 255) {
            if (!pack_tpdo(d, s, n, data))
                HAND(d);
            have = 1;
            due = !t->has_last || memcmp(data, t->last, (size_t)c->nbytes) != 0;
        }
        if (!due && c->has_event_timer && now + d->time_eps >= t->next_event)
            due = 1;
        if (!due && !t->pending)
            continue;
        if (now + d->time_eps < t->inhibit_until) {
            t->pending = 1;
            continue;
        }
        t->pending = 0;
        if (!send_tpdo(d, s, n, have ? data : NULL, now))
            HAND(d);
    }
    return 1;
}

/* DriveNode._cycle in operation enabled, an analog mode: 0 where an alarm is found (the Python path trips it) */
static int cycle(DriveLoop *d, struct dstate *s)
{
    /* Amplifier.sense, with ShaftLink.latest_values */
    if (s->link_frames != s->link_frames_seen) {
        s->link_frames_seen = s->link_frames;
        s->link_quiet = 0;
    } else if (s->link_frames) {
        s->link_quiet += 1;
    }
    if ((double)s->link_quiet >= d->shaft_lost_syncs)
        HAND(d);
    if (s->has_latest) {
        if (!(isfinite(s->latest_angle) && isfinite(s->latest_velocity)))
            HAND(d);
        s->last_angle = s->latest_angle;
        s->velocity_rpm = s->latest_velocity * d->rpm_per_rad_s;
    }
    double velocity = s->velocity_rpm;
    double x = floor(s->last_angle / d->two_pi * d->counts_per_rev);
    if (!(fabs(x) < 4e18))
        HAND(d);
    long long counts = (long long)x, v;
    long long shift = (long long)d->position_shift;
    s->v[V_POSITION] = ((counts + shift + (1LL << 31)) & 0xFFFFFFFFLL) - (1LL << 31);
    s->v[V_ENCODER] = counts & (d->counter_modulus - 1);
    if (!round_ll(velocity, &v))
        HAND(d);
    s->v[V_VELOCITY] = clamp_ll(v, INT32_MIN, INT32_MAX);
    if (!round_ll(velocity * d->speed_monitor_scale * 1000.0, &v))
        HAND(d);
    s->v[V_SPEED_MONITOR] = clamp_ll(v, -d->monitor_max, d->monitor_max);
    if (fabs(velocity) > d->overspeed_threshold)
        HAND(d);
    /* DriveNode._targets */
    s->syncs_since_command += 1;
    if (d->command_timeout && s->syncs_since_command > d->command_timeout)
        HAND(d);
    double command = (double)s->v[V_ANALOG] * d->lsb * d->analog_scale;
    int has_speed = d->speed_target_mode != 0;
    double speed_target = has_speed ? command : 0.0, current_target = has_speed ? 0.0 : command;
    /* Amplifier.control, powered */
    s->limited = 0;
    if (has_speed) {
        if (fabs(speed_target) > d->max_speed) {
            speed_target = copysign(d->max_speed, speed_target);
            s->limited = 1;
        }
        double error = (speed_target - velocity) / d->rpm_per_rad_s;
        current_target = d->speed_kp * error + s->integral;
        if (fabs(current_target) < d->peak_current) {
            s->integral += d->speed_ki * error * d->dt;
            double low = -d->peak_current, m = s->integral < d->peak_current ? s->integral : d->peak_current;
            s->integral = m > low ? m : low; /* max(-peak, min(peak, integral)) */
        }
    }
    if (fabs(current_target) > d->peak_current) {
        current_target = copysign(d->peak_current, current_target);
        s->limited = 1;
    }
    s->current += (current_target - s->current) * d->alpha;
    s->current_command = current_target;
    s->speed_command = has_speed ? speed_target : 0.0;
    if (fabs(s->current) > d->overcurrent_threshold)
        HAND(d);
    if (d->speed_mode && has_speed) {
        if (fabs(speed_target - velocity) > d->following_error_threshold) {
            s->following_count += 1;
            if ((double)s->following_count >= d->following_error_time)
                HAND(d);
        } else {
            s->following_count = 0;
        }
    } else {
        s->following_count = 0;
    }
    /* Amplifier.actuate, powered: the torque to the link, the actual values */
    double torque = d->torque_constant * s->current;
    unsigned char frame[8];
    memcpy(frame, &torque, 8);
    if (!send(d, s, K_TORQUE, frame, 8))
        HAND(d);
    double rated = d->rated_current != 0.0 ? d->rated_current : 1.0;
    if (!round_ll(s->current / rated * 1000.0, &v))
        HAND(d);
    s->v[V_TORQUE] = s->v[V_CURRENT] = clamp_ll(v, INT16_MIN, INT16_MAX);
    if (!round_ll(s->current * 1000.0, &v))
        HAND(d);
    s->v[V_CURRENT_MONITOR] = clamp_ll(v, INT16_MIN, INT16_MAX);
    /* DriveNode._status in operation enabled, not a motion mode nor a cyclic one */
    double speed = fabs(velocity);
    long long bits = s->limited ? d->sw_internal_limit : 0;
    if (speed > d->warning_fraction * d->overspeed_threshold ||
        fabs(s->current) > d->warning_fraction * d->overcurrent_threshold || !d->main_power)
        bits |= d->sw_warning;
    int reached = d->speed_mode ? fabs(s->speed_command - velocity) <= d->velocity_window
                                : fabs(s->current_command - s->current) <= d->torque_reached_fraction * rated;
    if (reached)
        bits |= d->sw_target_reached;
    s->dynamic_bits = bits;
    s->v[V_STATUSWORD] = d->base_word | bits;
    return 1;
}

/* CanopenSlave._handle_sync with DriveNode._on_sync */
static int handle_sync(DriveLoop *d, struct dstate *s, double now)
{
    s->c_syncs += 1;
    if (s->has_latched) { /* RPDO1 applied: DriveNode._on_write of the analog command, then _on_rpdo */
        long long value = s->latched;
        s->has_latched = 0;
        s->syncs_since_command = 0;
        if (value < d->code_min || value > d->code_max) {
            s->c_dac_clamped += 1;
            value = clamp_ll(value, d->code_min, d->code_max);
        }
        s->v[V_ANALOG] = value;
    }
    s->last_sync = now;
    s->has_last_sync = 1;
    if (!cycle(d, s))
        HAND(d);
    for (int n = 0; n < MAX_TPDO; n++) {
        const struct tpdo_conf *c = &d->tc[n];
        if (!c->valid || c->trans_type > 240)
            continue;
        struct tpdo_state *t = &s->t[n];
        if (c->trans_type == 0) {
            unsigned char data[DATA_MAX];
            if (!pack_tpdo(d, s, n, data))
                HAND(d);
            if ((!t->has_last || memcmp(data, t->last, (size_t)c->nbytes) != 0) && !send_tpdo(d, s, n, data, now))
                HAND(d);
        } else {
            t->sync_count += 1;
            if (t->sync_count >= c->trans_type) {
                t->sync_count = 0;
                if (!send_tpdo(d, s, n, NULL, now))
                    HAND(d);
            }
        }
    }
    for (int n = 0; n < MAX_TPDO; n++)
        if (d->tc[n].valid && (d->tc[n].trans_type == 254 || d->tc[n].trans_type == 255) &&
            s->t[n].next_event == INFINITY)
            s->t[n].next_event = now;
    return 1;
}

/* CanopenSlave.poll with DriveNode._on_poll: 0 where a timer is the Python path's */
static int poll(DriveLoop *d, struct dstate *s, double now)
{
    if (now >= s->next_heartbeat) {
        unsigned char b = (unsigned char)d->nmt_byte;
        if (!send(d, s, K_HEARTBEAT, &b, 1))
            HAND(d);
        s->next_heartbeat += d->heartbeat_period;
        if (s->next_heartbeat <= now)
            s->next_heartbeat = now + d->heartbeat_period;
    }
    if (now + d->time_eps >= s->rpdo_deadline || now + d->time_eps >= d->other_due)
        HAND(d); /* an RPDO's deadline: the command timeout alarm */
    if (d->sync_loss_rule && s->has_last_sync && now >= s->last_sync + d->sync_loss_span)
        HAND(d); /* the SYNC-loss timer */
    return service_events(d, s, now);
}

/* CanopenSlave.next_deadline with DriveNode._hook_deadline (INFINITY: none) */
static double next_deadline(DriveLoop *d, const struct dstate *s)
{
    double due = s->next_heartbeat;
    if (d->sync_loss_rule && s->has_last_sync && s->last_sync + d->sync_loss_span < due)
        due = s->last_sync + d->sync_loss_span;
    if (s->rpdo_deadline < due)
        due = s->rpdo_deadline;
    if (d->other_due < due)
        due = d->other_due;
    for (int n = 0; n < MAX_TPDO; n++) {
        const struct tpdo_conf *c = &d->tc[n];
        if (!c->valid || (c->trans_type != 254 && c->trans_type != 255))
            continue;
        const struct tpdo_state *t = &s->t[n];
        double e;
        if (t->pending)
            e = t->inhibit_until;
        else if (c->has_event_timer && t->next_event != INFINITY)
            e = t->next_event >= t->inhibit_until ? t->next_event : t->inhibit_until;
        else
            continue;
        if (e < due)
            due = e;
    }
    return due;
}

/* ---- the receive ---------------------------------------------------------------------------------------- */

/* The frames of ready[] in the lock-step order: the link frames first (ServoDrive._step latches the shaft
 * before SYNC samples it), then the CANopen ones by instant; 0 where the order is the Python path's to
 * decide (two CANopen frames at one instant: its key ranks their senders) */
static int order(DriveLoop *d)
{
    for (int i = 1; i < d->q.n_ready; i++) {
        struct hil_record r = d->q.ready[i];
        int j = i - 1;
        while (j >= 0 && d->q.ready[j].t > r.t) {
            d->q.ready[j + 1] = d->q.ready[j];
            j--;
        }
        d->q.ready[j + 1] = r;
    }
    int canopen_at = -1;
    int64_t last_t = 0;
    for (int i = 0; i < d->q.n_ready; i++) {
        if (d->q.ready[i].gseg == d->mech_gseg)
            continue;
        if (canopen_at >= 0 && d->q.ready[i].t == last_t)
            HAND(d);
        canopen_at = i, last_t = d->q.ready[i].t;
    }
    return 1;
}

/* One step on s from the frames in ready[]: 1 done, 0 the Python path's. *sync_t gets each SYNC's stamp. */
static int step(DriveLoop *d, struct dstate *s, double now, double *sync_t, int *n_sync)
{
    int shafts = 0;
    int64_t shaft_t = 0;
    for (int i = 0; i < d->q.n_ready; i++) { /* ShaftLink.accept, before the CANopen frames; the newest stays */
        const struct hil_record *r = &d->q.ready[i];
        if (r->gseg != d->mech_gseg)
            continue;
        if (r->arb != d->shaft_id || (r->flags & d->shaft_reject_flags) || r->length != 16 ||
            (shafts++ && r->t == shaft_t))
            HAND(d);
        shaft_t = r->t;
        s->link_frames += 1;
        memcpy(&s->latest_angle, r->data, 8);
        memcpy(&s->latest_velocity, r->data + 8, 8);
        s->has_latest = 1;
    }
    for (int i = 0; i < d->q.n_ready; i++) { /* CanopenSlave.handle of each */
        const struct hil_record *r = &d->q.ready[i];
        if (r->gseg == d->mech_gseg)
            continue;
        if (r->gseg != d->can_gseg || (r->flags & d->reject_flags))
            HAND(d);
        s->c_frames += 1;
        if (r->arb == d->sync_cob && r->length <= 1) {
            if (*n_sync >= 4 || !handle_sync(d, s, now))
                HAND(d);
            sync_t[(*n_sync)++] = (double)r->t / 1e9;
        } else if (r->arb == d->rpdo_cob && r->length == d->rpdo_size && d->rpdo_size == 2) {
            s->c_rpdos += 1;
            if (d->rpdo_event_s != 0.0)
                s->rpdo_deadline = now + d->rpdo_event_s;
            s->latched = (int16_t)(r->data[0] | r->data[1] << 8);
            s->has_latched = 1;
        } else {
            HAND(d);
        }
        if (!service_events(d, s, now))
            HAND(d);
    }
    return poll(d, s, now);
}

/* the frames of s's outbox, routed */
static int outbox(DriveLoop *d, struct dstate *s, struct hil_frame *frames)
{
    for (int k = 0; k < s->n_out; k++) {
        struct out *o = &s->out[k];
        frames[k] = d->route[o->kind];
        frames[k].data = o->data;
        frames[k].len = o->len;
        frames[k].dlc = o->len;
    }
    return s->n_out;
}

/* run(until_s, alive, generation, drive) -> reason: steps until BATCH SYNCs, bus time until_s, the drive's stop,
 * or one that is the Python path's (its records then in held()) */
static PyObject *DriveLoop_run(DriveLoop *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "run(until_s, alive, generation, drive)");
        return NULL;
    }
    double until = args[0] == Py_None ? INFINITY : PyFloat_AsDouble(args[0]);
    PyObject *alive = args[1];
    self->generation = (uint32_t)PyLong_AsUnsignedLong(args[2]);
    self->drive = args[3]; /* borrowed: run()'s caller holds it */
    if (PyErr_Occurred())
        return NULL;
    self->n_rows = 0;
    lq_clear(&self->q);
    int reason = R_BATCH;
    for (int steps = 0; self->n_rows < BATCH && steps < MAX_STEPS; steps++) {
        double now = (double)self->held_ns / 1e9;
        if (now >= until) {
            reason = R_UNTIL;
            break;
        }
        PyObject *stopped = PyObject_GetAttrString(self->drive, "_stopped");
        int stop = stopped == NULL ? -1 : PyObject_IsTrue(stopped);
        Py_XDECREF(stopped);
        if (stop < 0)
            return NULL;
        if (stop) { /* ServoDrive.run's loop ends at its next turn */
            reason = R_UNTIL;
            break;
        }
        /* ServoDrive._step: the deadline, then recv_until(deadline) and the frames that came with it */
        double deadline = now + self->slice;
        double due = next_deadline(self, &self->st);
        if (due < deadline)
            deadline = due > now ? due : now;
        self->q.n_ready = self->q.next_ready = 0; /* a step takes all its records */
        int first;
        if ((api->pending(self->base, self->index_slot) || lq_due_later(&self->q, self->held_ns)) &&
            lq_pull(api, self->base, self->index_slot, self->held_ns, &self->q, &first) < 0) {
            self->why_line = __LINE__;
            reason = R_STEP;
            break;
        }
        double timeout = deadline - now;
        if (!self->q.n_ready && timeout > 0.0) {
            double ns = nearbyint(timeout * 1e9);
            int64_t wake = self->held_ns + (ns > 1.0 ? (int64_t)ns : 1);
            struct hil_frame frames[OUT_MAX];
            int nf = outbox(self, &self->st, frames);
            int written;
            int status = lq_wait(api, self->base, self->tid, self->index_slot, wake, &self->q, self->never,
                                 self->wakes_flag, self->generation, frames, nf, alive, &self->held_ns, &written);
            if (written)
                self->st.n_out = 0;
            if (status < 0)
                return NULL;
            if (status > 0) {
                reason = R_BLOCK;
                break;
            }
            if (lq_pull(api, self->base, self->index_slot, self->held_ns, &self->q, &first) < 0) {
                self->why_line = __LINE__;
                reason = R_STEP;
                break;
            }
        }
        now = (double)self->held_ns / 1e9;
        double woke = monotonic();
        if (!order(self)) {
            self->why_line = __LINE__;
            reason = R_STEP;
            break;
        }
        struct dstate s = self->st;
        double sync_t[4];
        int n_sync = 0;
        if (!step(self, &s, now, sync_t, &n_sync) || self->n_rows + n_sync > BATCH) {
            if (self->n_rows + n_sync > BATCH)
                self->why_line = __LINE__;
            reason = R_STEP;
            break;
        }
        self->st = s;
        self->q.n_ready = 0;
        self->steps += 1;
        double done = monotonic();
        for (int k = 0; k < n_sync; k++) {
            double *row = self->rows[self->n_rows];
            row[0] = sync_t[k], row[1] = done - woke, row[2] = done;
            self->rows_late[self->n_rows] = now - sync_t[k] > self->late_after;
            self->n_rows += 1;
        }
        if (self->st.n_out) { /* paced: this step's frames go out now */
            struct hil_frame frames[OUT_MAX];
            int written, status = lq_send_now(api, self->base, self->tid, self->index_slot, self->generation, frames,
                                              outbox(self, &self->st, frames), &self->held_ns, &written);
            if (written)
                self->st.n_out = 0;
            if (status < 0)
                return NULL;
            if (status > 0) {
                reason = R_BLOCK;
                break;
            }
        }
    }
    if (reason == R_STEP)
        self->handed += 1;
    return PyLong_FromLong(reason);
}

/* ---- what the Python side reads and sets ----------------------------------------------------------------- */

/* held() -> (due records in arrival order, later records): what run() pulled and did not take */
static PyObject *DriveLoop_held(DriveLoop *self, PyObject *unused) { return lq_held(&self->q); }

/* take_outbox() -> [(kind, data), ...]: the frames of this instant not yet written; taking them clears them */
static PyObject *DriveLoop_take_outbox(DriveLoop *self, PyObject *unused)
{
    PyObject *list = PyList_New(0);
    if (list == NULL)
        return NULL;
    for (int k = 0; k < self->st.n_out; k++) {
        PyObject *item = Py_BuildValue("(iy#)", self->st.out[k].kind, (const char *)self->st.out[k].data,
                                       (Py_ssize_t)self->st.out[k].len);
        if (item == NULL || PyList_Append(list, item) < 0) {
            Py_XDECREF(item);
            Py_DECREF(list);
            return NULL;
        }
        Py_DECREF(item);
    }
    self->st.n_out = 0;
    return list;
}

/* route(kind, targets or None, arb, flags): the frame kind's route (hil/_native_api.h parse_targets) */
static PyObject *DriveLoop_route(DriveLoop *self, PyObject *const *args, Py_ssize_t nargs)
{
    /* the torque frame on the mechanics' segment, the rest on the bus */
    long gseg = nargs > 0 && PyLong_Check(args[0]) && PyLong_AsLong(args[0]) == K_TORQUE ? self->mech_gseg
                                                                                          : self->can_gseg;
    if (lq_route(api, args, nargs, K_COUNT, gseg, self->route, self->routed) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* tpdo(n, trans_type, nbytes, event_timer_s or None, inhibit_s or None, template, ((offset, size, signed, slot),
 * ...)) sets TPDO n's constants; tpdo(n, None) marks it not valid */
static PyObject *DriveLoop_tpdo(DriveLoop *self, PyObject *args)
{
    int n, trans_type, nbytes;
    PyObject *event, *inhibit, *live;
    Py_buffer template_;
    if (PyTuple_GET_SIZE(args) == 2) {
        if (!PyArg_ParseTuple(args, "iO", &n, &event) || n < 0 || n >= MAX_TPDO)
            return PyErr_Occurred() ? NULL : PyErr_Format(PyExc_ValueError, "TPDO index out of range");
        self->tc[n].valid = 0;
        Py_RETURN_NONE;
    }
    if (!PyArg_ParseTuple(args, "iiiOOy*O!", &n, &trans_type, &nbytes, &event, &inhibit, &template_, &PyTuple_Type,
                          &live))
        return NULL;
    struct tpdo_conf *c = NULL;
    if (n < 0 || n >= MAX_TPDO || nbytes < 0 || nbytes > DATA_MAX || template_.len != nbytes ||
        PyTuple_GET_SIZE(live) > MAX_LIVE) {
        PyErr_SetString(PyExc_ValueError, "TPDO: index, size, template or live fields out of range");
        goto fail;
    }
    c = &self->tc[n];
    memset(c, 0, sizeof *c);
    c->trans_type = trans_type, c->nbytes = nbytes;
    c->has_event_timer = event != Py_None;
    c->event_timer_s = c->has_event_timer ? PyFloat_AsDouble(event) : 0.0;
    c->has_inhibit = inhibit != Py_None;
    c->inhibit_s = c->has_inhibit ? PyFloat_AsDouble(inhibit) : 0.0;
    if (PyErr_Occurred())
        goto fail;
    memcpy(c->template_, template_.buf, (size_t)nbytes);
    c->nlive = (int)PyTuple_GET_SIZE(live);
    for (int k = 0; k < c->nlive; k++) {
        int off, size, sign, slot;
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(live, k), "iiii", &off, &size, &sign, &slot))
            goto fail;
        if (off < 0 || size < 1 || size > 8 || off + size > nbytes || slot < 0 || slot >= V_COUNT) {
            PyErr_SetString(PyExc_ValueError, "TPDO live field out of range");
            goto fail;
        }
        c->live_off[k] = off, c->live_size[k] = size, c->live_signed[k] = sign, c->live_slot[k] = slot;
    }
    c->valid = 1;
    PyBuffer_Release(&template_);
    Py_RETURN_NONE;
fail:
    if (c != NULL)
        c->valid = 0;
    PyBuffer_Release(&template_);
    return NULL;
}

/* tpdo_state(n) -> (sync_count, next_event, inhibit_until, pending, last_sent or None); tpdo_state(n, that) */
static PyObject *DriveLoop_tpdo_state(DriveLoop *self, PyObject *args)
{
    int n;
    PyObject *value = NULL;
    if (!PyArg_ParseTuple(args, "i|O", &n, &value))
        return NULL;
    if (n < 0 || n >= MAX_TPDO)
        return PyErr_Format(PyExc_ValueError, "TPDO index out of range");
    struct tpdo_state *t = &self->st.t[n];
    if (value == NULL)
        return Py_BuildValue("(LddOO)", t->sync_count, t->next_event, t->inhibit_until, t->pending ? Py_True : Py_False,
                             t->has_last ? PyBytes_FromStringAndSize((const char *)t->last, self->tc[n].nbytes)
                                         : Py_NewRef(Py_None));
    long long sync_count;
    int pending;
    double next_event, inhibit_until;
    PyObject *last;
    if (!PyArg_ParseTuple(value, "LddpO", &sync_count, &next_event, &inhibit_until, &pending, &last))
        return NULL;
    memset(t->last, 0, DATA_MAX);
    t->has_last = last != Py_None;
    if (t->has_last) {
        char *buf;
        Py_ssize_t len;
        if (PyBytes_AsStringAndSize(last, &buf, &len) < 0)
            return NULL;
        if (len > DATA_MAX)
            return PyErr_Format(PyExc_ValueError, "last_sent of %zd bytes", len);
        memcpy(t->last, buf, (size_t)len);
    }
    t->sync_count = sync_count, t->next_event = next_event, t->inhibit_until = inhibit_until, t->pending = pending;
    Py_RETURN_NONE;
}

/* the values of the objects the loop changes, in the V_ order; and setting them */
static PyObject *DriveLoop_get_values(DriveLoop *self, void *unused)
{
    PyObject *t = PyTuple_New(V_COUNT);
    for (int k = 0; t != NULL && k < V_COUNT; k++) {
        PyObject *v = PyLong_FromLongLong(self->st.v[k]);
        if (v == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, k, v);
    }
    return t;
}

static int DriveLoop_set_values(DriveLoop *self, PyObject *value, void *unused)
{
    if (value == NULL || !PyTuple_Check(value) || PyTuple_GET_SIZE(value) != V_COUNT) {
        PyErr_Format(PyExc_TypeError, "values: a tuple of %d ints", V_COUNT);
        return -1;
    }
    long long v[V_COUNT];
    for (int k = 0; k < V_COUNT; k++) {
        v[k] = PyLong_AsLongLong(PyTuple_GET_ITEM(value, k));
        if (v[k] == -1 && PyErr_Occurred())
            return -1;
    }
    memcpy(self->st.v, v, sizeof v);
    return 0;
}

static PyObject *DriveLoop_rows(DriveLoop *self, PyObject *unused)
{
    return lq_rows(self->rows, self->rows_late, self->n_rows);
}

static PyGetSetDef DriveLoop_getset[] = {
    {"values", (getter)DriveLoop_get_values, (setter)DriveLoop_set_values, "the live objects' values", NULL},
    {NULL}};

#define M(name, type) {#name, type, offsetof(DriveLoop, name), 0, NULL}
#define S(name, type) {#name, type, offsetof(DriveLoop, st.name), 0, NULL}
static PyMemberDef DriveLoop_members[] = {
    M(held_ns, T_LONGLONG), M(wakes_flag, T_LONGLONG), M(reject_flags, T_LONGLONG), M(shaft_reject_flags, T_LONGLONG), M(mech_gseg, T_LONG), M(can_gseg, T_LONG),
    M(sync_cob, T_LONGLONG), M(rpdo_cob, T_LONGLONG), M(rpdo_size, T_LONGLONG), M(shaft_id, T_LONGLONG),
    M(nmt_byte, T_LONGLONG), M(slice, T_DOUBLE), M(time_eps, T_DOUBLE), M(lsb, T_DOUBLE), M(analog_scale, T_DOUBLE),
    M(sync_loss_span, T_DOUBLE), M(other_due, T_DOUBLE), M(heartbeat_period, T_DOUBLE), M(rpdo_event_s, T_DOUBLE),
    M(dt, T_DOUBLE), M(alpha, T_DOUBLE), M(counts_per_rev, T_DOUBLE), M(shaft_lost_syncs, T_DOUBLE),
    M(position_shift, T_DOUBLE), M(two_pi, T_DOUBLE), M(rpm_per_rad_s, T_DOUBLE), M(max_speed, T_DOUBLE),
    M(speed_kp, T_DOUBLE), M(speed_ki, T_DOUBLE), M(peak_current, T_DOUBLE), M(overcurrent_threshold, T_DOUBLE),
    M(overspeed_threshold, T_DOUBLE), M(following_error_threshold, T_DOUBLE), M(following_error_time, T_DOUBLE),
    M(torque_constant, T_DOUBLE), M(rated_current, T_DOUBLE), M(speed_monitor_scale, T_DOUBLE),
    M(warning_fraction, T_DOUBLE), M(torque_reached_fraction, T_DOUBLE), M(velocity_window, T_DOUBLE),
    M(late_after, T_DOUBLE), M(speed_target_mode, T_LONGLONG), M(speed_mode, T_LONGLONG),
    M(command_timeout, T_LONGLONG), M(sync_loss_rule, T_LONGLONG), M(base_word, T_LONGLONG), M(main_power, T_LONGLONG),
    M(code_min, T_LONGLONG), M(code_max, T_LONGLONG), M(monitor_max, T_LONGLONG), M(counter_modulus, T_LONGLONG),
    M(sw_internal_limit, T_LONGLONG), M(sw_warning, T_LONGLONG), M(sw_target_reached, T_LONGLONG),
    M(steps, T_LONGLONG), M(why_line, T_LONGLONG), M(handed, T_LONGLONG),
    S(current, T_DOUBLE), S(current_command, T_DOUBLE), S(speed_command, T_DOUBLE), S(integral, T_DOUBLE),
    S(velocity_rpm, T_DOUBLE), S(last_angle, T_DOUBLE), S(limited, T_LONGLONG), S(following_count, T_LONGLONG),
    S(link_frames, T_LONGLONG), S(link_frames_seen, T_LONGLONG), S(link_quiet, T_LONGLONG), S(has_latest, T_LONGLONG),
    S(latest_angle, T_DOUBLE), S(latest_velocity, T_DOUBLE), S(syncs_since_command, T_LONGLONG),
    S(has_last_sync, T_LONGLONG), S(dynamic_bits, T_LONGLONG), S(has_latched, T_LONGLONG), S(latched, T_LONGLONG),
    S(last_sync, T_DOUBLE), S(rpdo_deadline, T_DOUBLE), S(next_heartbeat, T_DOUBLE), S(c_frames, T_LONGLONG),
    S(c_syncs, T_LONGLONG), S(c_rpdos, T_LONGLONG), S(c_tpdos, T_LONGLONG), S(c_dac_clamped, T_LONGLONG),
    {NULL}};

static PyMethodDef DriveLoop_methods[] = {
    {"run", (PyCFunction)(void (*)(void))DriveLoop_run, METH_FASTCALL, "steps until a batch, until_s or a hand-over"},
    {"held", (PyCFunction)DriveLoop_held, METH_NOARGS, "the records pulled and not taken"},
    {"take_outbox", (PyCFunction)DriveLoop_take_outbox, METH_NOARGS, "the frames not yet written"},
    {"route", (PyCFunction)(void (*)(void))DriveLoop_route, METH_FASTCALL, "a frame kind's route"},
    {"tpdo", (PyCFunction)DriveLoop_tpdo, METH_VARARGS, "a TPDO's constants"},
    {"tpdo_state", (PyCFunction)DriveLoop_tpdo_state, METH_VARARGS, "a TPDO's state, read or set"},
    {"rows", (PyCFunction)DriveLoop_rows, METH_NOARGS, "the loop figures of the last run()"},
    {NULL}};

static PyTypeObject DriveLoopType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "hil.servo_drive._loop.DriveLoop",
    .tp_basicsize = sizeof(DriveLoop),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "ServoDrive's steady-state steps, compiled (hil/servo_drive/compiled.py drives it)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)DriveLoop_init,
    .tp_dealloc = (destructor)DriveLoop_dealloc,
    .tp_methods = DriveLoop_methods,
    .tp_members = DriveLoop_members,
    .tp_getset = DriveLoop_getset,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "hil.servo_drive._loop",
                                    "The servo drive's steady-state loop, compiled", -1, NULL};

PyMODINIT_FUNC PyInit__loop(void)
{
    if (PyType_Ready(&DriveLoopType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    if (PyModule_AddObjectRef(m, "DriveLoop", (PyObject *)&DriveLoopType) < 0 ||
        PyModule_AddIntConstant(m, "R_BATCH", R_BATCH) < 0 || PyModule_AddIntConstant(m, "R_UNTIL", R_UNTIL) < 0 ||
        PyModule_AddIntConstant(m, "R_STEP", R_STEP) < 0 || PyModule_AddIntConstant(m, "R_BLOCK", R_BLOCK) < 0 ||
        PyModule_AddIntConstant(m, "MAX_TPDO", MAX_TPDO) < 0 || PyModule_AddIntConstant(m, "DATA_MAX", DATA_MAX) < 0 ||
        PyModule_AddIntConstant(m, "K_TORQUE", K_TORQUE) < 0 || PyModule_AddIntConstant(m, "K_HEARTBEAT", K_HEARTBEAT) < 0 ||
        PyModule_AddIntConstant(m, "K_TPDO", K_TPDO) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    PyObject *slots = Py_BuildValue("(sssssssss)", "position", "encoder", "velocity", "speed_monitor", "torque",
                                    "current", "current_monitor", "statusword", "analog");
    if (slots == NULL || PyModule_AddObject(m, "VALUES", slots) < 0) {
        Py_XDECREF(slots);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
