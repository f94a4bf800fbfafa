/* The compiled 8 kHz loops of a UNIQ axis: the card's (hil/uniq/card.py, CardLoop: UniqCard.step with its
 * wait, its sample, firmware_models.uniq_current/uniq_voltage's step_values and its command frame) and the
 * amplifier's (hil/uniq/amp_process.py, AmpLoop: AmpProcess.step with its waits, its frames and the PWM
 * model of hil/amplifier/_rl_core.h), many card periods per call, without a Python frame. In a CPython
 * process on this VM a period cost 46-64 us, most of it the interpreter around the wait and the receive
 * (docs/uniq.md, "Cost"); here 12-16 us, most of it the kernel's wake-up.
 *
 * It is the Python path written again operation for operation, in the same order, so it gives the same
 * frames, sensor words and state bit for bit (tests/uniq/test_uniq_fast.py runs both on the same bus): the
 * receive of HilBus.recv_until on the ring (hil/bus/ring.py), through hil._native's C API
 * (hil/_native_api.h); Python's float % and math.floor restated; no fused multiply-add (setup.py builds
 * it with -ffp-contract=off). Every constant, layout offset and gain comes in from the Python side, which
 * declares it. Whatever a loop does not handle it hands back to Python: several frames waiting or two due
 * at one instant, a frame delayed by a fault rule or a bad one, routes out of date, a torn dual-port RAM
 * copy. HIL_PURE_PYTHON=1 (or =hil.uniq._fast) selects the Python loops.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>
#include <zlib.h>

#include "../_loop_queue.h"
#include "../_native_api.h"
#include "../amplifier/_rl_core.h"

static const struct hil_native_api *api;

/* Why run() returned (CardLoop.run's first item; hil/uniq/card.py names them) */
enum { R_BATCH, R_UNTIL, R_FRAMES, R_SAMPLE, R_BLOCK };

#define BATCH 64 /* card periods per call at most: the loop figures go to Python after each call */
#define MAX_FIELDS 16
#define SENSED_SIZE 48

/* Python's int % for a non-negative modulus */
static long long pyimod(long long a, long long m)
{
    long long r = a % m;
    return r < 0 ? r + m : r;
}

static long long clamp_word(double w, long long lo, long long hi)
{
    /* w if lo <= w <= hi else (hi if w > 0 else lo), as card.py writes it */
    return (w >= (double)lo && w <= (double)hi) ? (long long)w : (w > 0 ? hi : lo);
}

static double monotonic(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts); /* time.perf_counter's clock on Linux */
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

/* a field of a record: byte offset in the record, size, signed */
struct field {
    int offset, size, is_signed;
};

static long long get_field(const unsigned char *p, struct field f)
{
    unsigned long long v = 0;
    for (int i = f.size - 1; i >= 0; i--)
        v = v << 8 | p[f.offset + i];
    if (f.is_signed && f.size < 8 && (v >> (8 * f.size - 1)) & 1)
        v |= ~0ULL << (8 * f.size);
    return (long long)v;
}

static void put_field(unsigned char *p, struct field f, long long value)
{
    unsigned long long v = (unsigned long long)value;
    for (int i = 0; i < f.size; i++) {
        p[f.offset + i] = (unsigned char)v;
        v >>= 8;
    }
}

typedef struct {
    PyObject_HEAD
    /* the bus: hil._native's base address, this client's slot, its thread id */
    char *base;
    long index;
    uint32_t tid;
    int64_t never;
    /* the link: the sensed frame it takes, the command frame it sends */
    uint32_t sensed_id;
    int extended_flag;
    struct hil_frame command;
    unsigned char command_data[4];
    int has_command; /* a command frame written this instant, not yet out (it goes with the next wait) */
    uint32_t generation;
    /* the memory: the mapping, the dual-port RAM and the sensor structure */
    Py_buffer memory;
    int has_memory;
    Py_ssize_t dp_a, dp_b, sn_a, sn_b;
    struct field dp_torque, dp_mode, dp_velocity;
    struct field sn[MAX_FIELDS];
    int n_sn;
    struct field sn_seq;
    /* the card */
    double period, undervoltage, hot, gear, strain_lsb, per_degc, per_volt, per_amp, resolver_lsb, two_pi, torque_lsb;
    long long amp_lost_after, voltage_mode, words;
    long long f_amp_off, f_torque_limit, f_regen_dropout, f_over_temperature, c_reverse, c_regen_shunt, pwm_max;
    long long s_powered; /* the sensed frame's flag bit (link.py SensedFlag.POWERED) */
    /* current control */
    double c_tau_limit, c_amps_per_torque, c_adc_lsb, c_ki_t, c_integral_limit, c_kp, c_ke, c_v_bus;
    long long c_code_max;
    /* voltage control */
    long long v_kv, v_kt, v_kr, v_tau_small, v_tau_limit, v_seed, v_q16;
    /* state (CardLoop's members: hil/uniq/card.py copies them to and from the card) */
    double integral, last_reading, last_instant;
    long long counter, quiet, fault_bits;
    long long out_count, out_reverse, out_regen, out_limit, out_saturated, has_out;
    long long words_temperature, words_strain, words_bus_voltage, words_bus_current;
    int has_last;
    double last[8]; /* angle, velocity, current, bus_voltage, bus_current, temperature, torque, mean_current */
    long long last_powered;
    long long samples, sensed, amp_missing, bad_frames, current_samples, voltage_samples, torque_limits, dropouts;
    double compute_s;
    int64_t held_ns;
    /* paced: the records the Python path pulled and had not taken (RingPort.take_due), taken before the ring's */
    struct lq due;
    /* what the last run() got for the period it handed back (R_SAMPLE): the sensed frame, if one came */
    int hand_sensed;
    double hand[8];
    long long hand_powered;
    double hand_instant;
    /* the loop figures of the last run(): per period its instant, its work and when it ended */
    int n_rows;
    double rows[BATCH][3];
    long long rows_late[BATCH];
    double late_after;
} CardLoop;

static void CardLoop_dealloc(CardLoop *self)
{
    if (self->has_memory)
        PyBuffer_Release(&self->memory);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int parse_fields(PyObject *seq, struct field *out, int max, int *n)
{
    PyObject *fast = PySequence_Fast(seq, "fields must be a sequence of (offset, size, signed)");
    if (fast == NULL)
        return -1;
    Py_ssize_t len = PySequence_Fast_GET_SIZE(fast);
    if (len > max) {
        Py_DECREF(fast);
        PyErr_SetString(PyExc_ValueError, "too many fields");
        return -1;
    }
    for (Py_ssize_t i = 0; i < len; i++) {
        PyObject *t = PySequence_Fast_GET_ITEM(fast, i);
        if (!PyArg_ParseTuple(t, "iip", &out[i].offset, &out[i].size, &out[i].is_signed) || out[i].size < 1 ||
            out[i].size > 8 || out[i].offset < 0) {
            Py_DECREF(fast);
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "a field is (offset >= 0, size 1..8, signed)");
            return -1;
        }
    }
    *n = (int)len;
    Py_DECREF(fast);
    return 0;
}

static int parse_field(PyObject *t, struct field *out)
{
    int n;
    PyObject *one = PyTuple_Pack(1, t);
    if (one == NULL)
        return -1;
    int r = parse_fields(one, out, 1, &n);
    Py_DECREF(one);
    return r;
}

static int CardLoop_init(CardLoop *self, PyObject *args, PyObject *kw)
{
    static char *names[] = {"base", "index", "tid", "never", "sensed_id", "extended_flag", "command_gseg",
                            "command_arb", "command_flags", "memory", "dpram", "dp_torque", "dp_mode", "dp_velocity",
                            "sensors", "sensor_seq", "sensor_fields", "card", "flags", "current", "voltage",
                            "late_after", NULL};
    unsigned long long base;
    long index, command_gseg;
    unsigned long tid, sensed_id, command_arb;
    long command_flags;
    long long never;
    int extended_flag;
    PyObject *memory, *dp_torque, *dp_mode, *dp_velocity, *sensor_seq, *sensor_fields;
    PyObject *card, *flags, *current, *voltage;
    Py_ssize_t dp_a, dp_b, sn_a, sn_b;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "KlkLkilklO(nn)OOO(nn)OOO!O!O!O!d", names, &base, &index, &tid,
                                     &never, &sensed_id, &extended_flag, &command_gseg, &command_arb,
                                     &command_flags, &memory,
                                     &dp_a, &dp_b, &dp_torque, &dp_mode, &dp_velocity, &sn_a, &sn_b, &sensor_seq,
                                     &sensor_fields, &PyTuple_Type, &card, &PyTuple_Type, &flags, &PyTuple_Type,
                                     &current, &PyTuple_Type, &voltage, &self->late_after))
        return -1;
    self->base = (char *)(uintptr_t)base;
    self->index = index;
    self->tid = (uint32_t)tid;
    self->never = never;
    self->sensed_id = (uint32_t)sensed_id;
    self->extended_flag = extended_flag;
    memset(&self->command, 0, sizeof self->command);
    self->command.gseg = command_gseg;
    self->command.arb = (uint32_t)command_arb;
    self->command.flags = command_flags;
    self->command.dlc = 4;
    self->command.data = self->command_data;
    self->command.len = 4;
    if (self->has_memory) {
        PyBuffer_Release(&self->memory);
        self->has_memory = 0;
    }
    if (PyObject_GetBuffer(memory, &self->memory, PyBUF_WRITABLE) < 0)
        return -1;
    self->has_memory = 1;
    if (dp_a < 0 || dp_b - dp_a < 8 || dp_b > self->memory.len || sn_a < 0 || sn_b - sn_a < 8 ||
        sn_b > self->memory.len || sn_b - sn_a > 256) {
        PyErr_SetString(PyExc_ValueError, "a record's span is outside the mapping");
        return -1;
    }
    self->dp_a = dp_a, self->dp_b = dp_b, self->sn_a = sn_a, self->sn_b = sn_b;
    if (parse_field(dp_torque, &self->dp_torque) < 0 || parse_field(dp_mode, &self->dp_mode) < 0 ||
        parse_field(dp_velocity, &self->dp_velocity) < 0 || parse_field(sensor_seq, &self->sn_seq) < 0 ||
        parse_fields(sensor_fields, self->sn, MAX_FIELDS, &self->n_sn) < 0)
        return -1;
    if (self->n_sn != 11) {
        PyErr_SetString(PyExc_ValueError, "the sensor structure has 11 fields after seq");
        return -1;
    }
    if (!PyArg_ParseTuple(card, "dddddddddddLLL", &self->period, &self->undervoltage, &self->hot, &self->gear,
                          &self->strain_lsb, &self->per_degc, &self->per_volt, &self->per_amp, &self->resolver_lsb,
                          &self->two_pi, &self->torque_lsb, &self->amp_lost_after, &self->voltage_mode,
                          &self->words) ||
        !PyArg_ParseTuple(flags, "LLLLLLLL", &self->f_amp_off, &self->f_torque_limit, &self->f_regen_dropout,
                          &self->f_over_temperature, &self->c_reverse, &self->c_regen_shunt, &self->pwm_max,
                          &self->s_powered) ||
        !PyArg_ParseTuple(current, "ddddddddL", &self->c_tau_limit, &self->c_amps_per_torque, &self->c_adc_lsb,
                          &self->c_ki_t, &self->c_integral_limit, &self->c_kp, &self->c_ke, &self->c_v_bus,
                          &self->c_code_max) ||
        !PyArg_ParseTuple(voltage, "LLLLLpL", &self->v_kv, &self->v_kt, &self->v_kr, &self->v_tau_small,
                          &self->v_tau_limit, &self->v_seed, &self->v_q16))
        return -1;
    if (self->words <= 0 || self->v_q16 <= 0) {
        PyErr_SetString(PyExc_ValueError, "words and Q16 must be positive");
        return -1;
    }
    if (api == NULL && (api = hil_native_api_import()) == NULL)
        return -1;
    return 0;
}

/* ---- one sample: UniqCard._sample ------------------------------------------------------------------ */

struct cmd {
    long long count;
    int reverse, regen, limit, saturated;
};

/* firmware_models/uniq_current.py CurrentLoop.step_values */
static int current_step(CardLoop *c, double torque_command, double current, double motor_velocity, struct cmd *out)
{
    double limit_tau = c->c_tau_limit;
    int limit = torque_command > limit_tau || torque_command < -limit_tau;
    double tau = torque_command < limit_tau ? torque_command : limit_tau;
    if (!(tau > -limit_tau))
        tau = -limit_tau;
    double i_cmd = tau / c->c_amps_per_torque;
    double lsb = c->c_adc_lsb;
    double code = floor(current / lsb + 0.5);
    if (!isfinite(code))
        return -1; /* math.floor raises: the Python path says so */
    double code_max = (double)c->c_code_max;
    if (!(code < code_max))
        code = code_max;
    if (!(code > -code_max - 1))
        code = -code_max - 1;
    double reading = code * lsb;
    c->last_reading = reading;
    double e = i_cmd - reading;
    double limit_i = c->c_integral_limit;
    double integral = c->integral + c->c_ki_t * e;
    if (!(integral < limit_i))
        integral = limit_i;
    if (!(integral > -limit_i))
        integral = -limit_i;
    c->integral = integral;
    double v = c->c_kp * e + integral + c->c_ke * motor_velocity;
    double raw = floor((double)c->pwm_max * fabs(v) / c->c_v_bus + 0.5);
    if (!isfinite(raw))
        return -1;
    double pwm_max = (double)c->pwm_max;
    long long count = (long long)(raw < pwm_max ? raw : pwm_max);
    out->limit = limit;
    out->saturated = raw > pwm_max;
    if (v * i_cmd < 0.0) {
        out->count = c->pwm_max - count, out->reverse = v < 0.0, out->regen = 1;
    } else {
        out->count = count, out->reverse = v < 0.0 && count > 0, out->regen = 0;
    }
    return 0;
}

/* C's integer division: truncation toward zero (firmware_models/uniq_voltage.py _div) */
static long long cdiv(long long a, long long b) { return a / b; }

static long long llabs_(long long x) { return x < 0 ? -x : x; }

/* firmware_models/uniq_voltage.py VoltageLoop.step_values */
static void voltage_step(CardLoop *c, long long torque_command, long long velocity_command, struct cmd *out)
{
    long long tl = c->v_tau_limit;
    out->limit = llabs_(torque_command) > tl;
    long long tau = torque_command < tl ? torque_command : tl;
    if (tau < -tl)
        tau = -tl;
    long long w = velocity_command;
    long long t_term = cdiv(c->v_kt * tau, c->v_q16);
    if (tau * w < 0 && c->v_seed && llabs_(tau) < c->v_tau_small) {
        long long count = c->v_kr * llabs_(tau) / llabs_(w) + llabs_(t_term);
        out->count = count < c->pwm_max ? count : c->pwm_max;
        out->reverse = w < 0, out->regen = 1, out->saturated = 0;
        return;
    }
    long long total = cdiv(c->v_kv * w, c->v_q16) + t_term;
    long long count = llabs_(total) < c->pwm_max ? llabs_(total) : c->pwm_max;
    out->saturated = llabs_(total) > c->pwm_max;
    if (total * tau < 0) {
        out->count = c->pwm_max - count, out->reverse = total < 0, out->regen = 1;
    } else {
        out->count = count, out->reverse = total < 0 && count > 0, out->regen = 0;
    }
}

/* The dual-port RAM's words, from a copy whose CRC checks (RecordView.read). 0, or -1: no copy checked. */
static int read_dpram(CardLoop *c, long long *torque, long long *mode, long long *velocity)
{
    unsigned char copy[256];
    Py_ssize_t size = c->dp_b - c->dp_a;
    if (size > (Py_ssize_t)sizeof copy)
        return -1;
    for (int tries = 0; tries < 32; tries++) {
        memcpy(copy, (unsigned char *)c->memory.buf + c->dp_a, (size_t)size);
        /* CRC-32 of a record followed by its own CRC is zlib's residue for 4 zero bytes' CRC */
        uLong crc = crc32(0L, copy, (uInt)(size - 4));
        uint32_t stored = (uint32_t)copy[size - 4] | (uint32_t)copy[size - 3] << 8 | (uint32_t)copy[size - 2] << 16 |
                          (uint32_t)copy[size - 1] << 24;
        if ((uint32_t)crc == stored) {
            *torque = get_field(copy, c->dp_torque);
            *mode = get_field(copy, c->dp_mode);
            *velocity = get_field(copy, c->dp_velocity);
            return 0;
        }
    }
    return -1; /* torn: the Python path retries and reports */
}

/* RecordWriter.store of the sensor structure: seq + 1, the fields, the CRC-32, one copy into the mapping */
static void store_sensors(CardLoop *c, const long long *values)
{
    unsigned char copy[256];
    Py_ssize_t size = c->sn_b - c->sn_a;
    unsigned char *p = (unsigned char *)c->memory.buf + c->sn_a;
    memset(copy, 0, (size_t)size);
    long long seq = get_field(p, c->sn_seq);
    put_field(copy, c->sn_seq, (long long)(((unsigned long long)seq + 1) & 0xFFFFFFFFULL));
    for (int i = 0; i < c->n_sn; i++)
        put_field(copy, c->sn[i], values[i]);
    uint32_t crc = (uint32_t)crc32(0L, copy, (uInt)(size - 4));
    copy[size - 4] = (unsigned char)crc;
    copy[size - 3] = (unsigned char)(crc >> 8);
    copy[size - 2] = (unsigned char)(crc >> 16);
    copy[size - 1] = (unsigned char)(crc >> 24);
    memcpy(p, copy, (size_t)size);
}

/* UniqCard._sample on the sensed values s (NULL: none came). 0, or -1: hand this sample to Python (its
 * values are in hand[]) with nothing of it done. */
static int sample(CardLoop *c, const double *s_in, long long powered_in)
{
    long long tc, mode, vc;
    if (read_dpram(c, &tc, &mode, &vc) < 0)
        return -1;
    /* what a failing step would leave undone is not yet changed: the state is updated below only */
    const double *s;
    long long powered;
    long long quiet = c->quiet;
    if (s_in == NULL) {
        quiet += 1;
        s = c->has_last ? c->last : NULL;
        powered = c->last_powered;
    } else {
        quiet = 0;
        s = s_in;
        powered = powered_in;
    }
    double angle, velocity, current;
    int off;
    if (s != NULL) {
        angle = s[0], velocity = s[1], current = s[2];
        off = quiet >= c->amp_lost_after || !powered || s[3] < c->undervoltage;
    } else {
        angle = velocity = current = 0.0;
        off = 1;
    }
    long long faults = off ? c->f_amp_off : 0;
    struct cmd cmd;
    double integral0 = c->integral, reading0 = c->last_reading;
    int voltage = mode == c->voltage_mode;
    if (voltage) {
        voltage_step(c, tc, vc, &cmd);
    } else if (current_step(c, (double)tc * c->torque_lsb, current, velocity, &cmd) < 0) {
        c->integral = integral0, c->last_reading = reading0;
        return -1;
    }
    long long words[4] = {0, 0, 0, 0};
    if (s != NULL) {
        double w[4] = {floor(s[5] * c->per_degc + 0.5), floor(s[6] * c->gear / c->strain_lsb + 0.5),
                       floor(s[3] * c->per_volt + 0.5), floor(s[4] * c->per_amp + 0.5)};
        for (int k = 0; k < 4; k++)
            if (!isfinite(w[k])) {
                c->integral = integral0, c->last_reading = reading0;
                return -1;
            }
        words[0] = clamp_word(w[0], -32768, 32767);
        words[1] = clamp_word(w[1], -32768, 32767);
        words[2] = clamp_word(w[2], 0, 65535);
        words[3] = clamp_word(w[3], -32768, 32767);
    }
    /* from here on the sample happens: the state changes as the Python path changes it */
    c->samples += 1;
    if (s_in == NULL) {
        c->amp_missing += 1;
    } else {
        c->sensed += 1;
        memcpy(c->last, s_in, sizeof c->last);
        c->last_powered = powered_in;
        c->has_last = 1;
    }
    c->quiet = quiet;
    if (voltage)
        c->voltage_samples += 1;
    else
        c->current_samples += 1;
    if (off)
        c->integral = 0.0; /* current.reset(): no wind-up against an amplifier that is not there */
    if (cmd.limit) {
        faults |= c->f_torque_limit;
        c->torque_limits += 1;
    }
    if (cmd.regen && cmd.count == 0 && tc != 0) {
        faults |= c->f_regen_dropout;
        c->dropouts += 1;
    }
    if (s != NULL) {
        if (s[5] > c->hot)
            faults |= c->f_over_temperature;
        c->words_temperature = words[0], c->words_strain = words[1];
        c->words_bus_voltage = words[2], c->words_bus_current = words[3];
    }
    double turn = pymod(angle, c->two_pi);
    long long resolver = pyimod((long long)floor(turn / c->resolver_lsb), c->words);
    double joint = pymod(angle / c->gear, c->two_pi) / c->resolver_lsb;
    double coarse = floor(joint);
    c->counter = (c->counter + 1) & 0xFFFFFFFFLL;
    long long values[11] = {resolver,
                            pyimod((long long)coarse, c->words),
                            pyimod((long long)floor((joint - coarse) * (double)c->words), c->words),
                            c->words_temperature,
                            c->words_strain,
                            c->words_bus_voltage,
                            c->words_bus_current,
                            faults,
                            cmd.count,
                            cmd.regen ? 1 : 0,
                            c->counter};
    store_sensors(c, values);
    long long flags = (cmd.reverse ? c->c_reverse : 0) | (cmd.regen ? c->c_regen_shunt : 0);
    c->command_data[0] = (unsigned char)cmd.count;
    c->command_data[1] = (unsigned char)flags;
    c->command_data[2] = (unsigned char)resolver;
    c->command_data[3] = (unsigned char)(resolver >> 8);
    c->has_command = 1;
    c->fault_bits = faults;
    c->out_count = cmd.count, c->out_reverse = cmd.reverse, c->out_regen = cmd.regen;
    c->out_limit = cmd.limit, c->out_saturated = cmd.saturated, c->has_out = 1;
    return 0;
}

/* ---- the receive: HilBus.recv_until on the ring, one frame --------------------------------------- */

/* The sensed values of a record (link.py parse_sensed): 1, or 0 for anything else (a bad frame). */
static int parse_sensed(CardLoop *c, const struct hil_record *r, double *s, long long *powered)
{
    if (r->arb != c->sensed_id || (r->flags & c->extended_flag) || r->length != SENSED_SIZE)
        return 0;
    double a, w;
    float f[6];
    memcpy(&a, r->data, 8);
    memcpy(&w, r->data + 8, 8);
    memcpy(f, r->data + 16, sizeof f);
    double i = f[0], v = f[1], ib = f[2], temp = f[3], tq = f[4], mean = f[5];
    if (0.0 * a + 0.0 * w + 0.0 * i + 0.0 * v + 0.0 * ib + 0.0 * temp + 0.0 * tq + 0.0 * mean != 0.0)
        return 0;
    s[0] = a, s[1] = w, s[2] = i, s[3] = v, s[4] = ib, s[5] = temp, s[6] = tq, s[7] = mean;
    *powered = (r->data[40] & c->s_powered) != 0;
    return 1;
}

/* no record held for later: what the UNIQ loops give lq_wait (they hand a delayed frame to Python) */
static const struct lq no_later;

/* One recv_until(deadline): 1 with *rec taken, 0 for none, -1 (exception), or -(10 + reason) to hand the
 * period back to Python with nothing taken. Paced, the clock is the wall's: a record in the ring is due, and
 * a wake-up before the deadline with nothing come waits again, as python-can's recv does. */
static int recv_one(CardLoop *c, PyObject *alive, double deadline, struct hil_record *rec)
{
    int paced = !api->lockstep(c->base);
    int64_t wake = 0;
    for (int waited = 0;; waited = 1) {
        if (paced)
            c->held_ns = api->now_ns(c->base);
        if (c->due.next_ready < c->due.n_ready) {
            *rec = c->due.ready[c->due.next_ready++];
            return 1;
        }
        uint64_t n = api->pending(c->base, c->index);
        if (n == UINT64_MAX || (n > 1 && !paced))
            return -(10 + R_FRAMES); /* several in lock-step: its order sorts them (RingPort._pull) */
        if (n >= 1) {
            api->peek(c->base, c->index, 0, rec);
            if (n > 1) { /* paced, a card behind its amplifier: the backlog in the order it came, a period each */
                struct hil_record next;
                api->peek(c->base, c->index, 1, &next);
                if (next.t <= rec->t)
                    return -(10 + R_FRAMES); /* two at one instant: the Python path's order */
            }
            if (rec->t > c->held_ns)
                return -(10 + R_FRAMES); /* delayed by a fault rule: the future heap's */
            api->take(c->base, c->index, 1);
            return 1;
        }
        if (waited && (!paced || c->held_ns >= wake))
            return 0;
        if (!waited) {
            double now = (double)c->held_ns / 1e9;
            double timeout = deadline - now;
            if (!(timeout > 0.0))
                return 0; /* max(0.0, ...) <= 0: the end of a drain */
            double ns = nearbyint(timeout * 1e9); /* round(): half to even */
            wake = c->held_ns + (ns > 1.0 ? (int64_t)ns : 1);
        }
        int written = 0;
        int r = lq_wait(api, c->base, c->tid, c->index, wake, &no_later, c->never, 0, c->generation, &c->command,
                        c->has_command, alive, &c->held_ns, &written);
        if (written)
            c->has_command = 0;
        if (r == 1)
            return -(10 + R_BLOCK); /* routes out of date, fault rules, bus-off, a full ring: nothing written */
        if (r < 0)
            return -1;
    }
}

/* Paced, the command goes out as soon as the period has it, as the Python send writes it (lock-step, with the
 * next wait); refused by the fast path it stays for that wait, which hands it to Python. 0, or -1 with an
 * exception set. */
static int card_send_now(CardLoop *c)
{
    int64_t held;
    int written = 0;
    if (!c->has_command)
        return 0;
    if (lq_send_now(api, c->base, c->tid, c->index, c->generation, &c->command, 1, &held, &written) < 0)
        return -1;
    if (written)
        c->has_command = 0;
    return 0;
}

/* run(until_s, alive, generation, targets) -> reason: card periods until BATCH of them, bus time until_s
 * (None: no end), or something to hand back (hil/uniq/card.py). */
static PyObject *CardLoop_run(CardLoop *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "run(until_s, alive, generation, targets)");
        return NULL;
    }
    double until = args[0] == Py_None ? INFINITY : PyFloat_AsDouble(args[0]);
    PyObject *alive = args[1];
    self->generation = (uint32_t)PyLong_AsUnsignedLong(args[2]);
    if (PyErr_Occurred())
        return NULL;
    if (api->parse_targets(args[3], &self->command) < 0)
        return NULL;
    self->n_rows = 0;
    int reason = R_BATCH;
    while (self->n_rows < BATCH) {
        if ((double)self->held_ns / 1e9 >= until) {
            reason = R_UNTIL;
            break;
        }
        double last = self->last_instant;
        double deadline = last + 1.5 * self->period;
        double instant = last + self->period;
        double s[8];
        long long powered = 0;
        int got = 0;
        struct hil_record rec;
        int r;
        while ((r = recv_one(self, alive, deadline, &rec)) == 1) {
            if (parse_sensed(self, &rec, s, &powered)) {
                instant = (double)rec.t / 1e9;
                got = 1;
                break;
            }
            self->bad_frames += 1;
        }
        if (r == -1)
            return NULL;
        if (r < -1) {
            reason = -r - 10;
            break;
        }
        double t0 = monotonic();
        if (sample(self, got ? s : NULL, powered) < 0) {
            self->hand_sensed = got;
            memcpy(self->hand, s, sizeof s);
            self->hand_powered = powered;
            self->hand_instant = instant;
            reason = R_SAMPLE;
            break;
        }
        if (card_send_now(self) < 0)
            return NULL;
        double done = monotonic();
        double spent = done - t0;
        self->compute_s += spent;
        self->last_instant = instant;
        double *row = self->rows[self->n_rows];
        row[0] = instant, row[1] = spent, row[2] = done;
        self->rows_late[self->n_rows] = (double)self->held_ns / 1e9 - instant > self->late_after;
        self->n_rows += 1;
    }
    return PyLong_FromLong(reason);
}

/* the loop figures of the last run(): [(instant, spent, done, late), ...] (hil.loopstats.record_rows's) */
static PyObject *CardLoop_rows(CardLoop *self, PyObject *unused)
{
    return lq_rows(self->rows, self->rows_late, self->n_rows);
}

/* the command frame written at this instant and not yet out, as bytes (None: none); taking it clears it */
static PyObject *CardLoop_take_command(CardLoop *self, PyObject *unused)
{
    if (!self->has_command)
        Py_RETURN_NONE;
    self->has_command = 0;
    return PyBytes_FromStringAndSize((const char *)self->command_data, 4);
}

/* put_command(data): the command frame of this instant that the Python path sent and has not written yet:
 * it goes with the loop's first wait */
static PyObject *CardLoop_put_command(CardLoop *self, PyObject *arg)
{
    Py_buffer view;
    if (PyObject_GetBuffer(arg, &view, PyBUF_SIMPLE) < 0)
        return NULL;
    if (view.len != 4) {
        PyBuffer_Release(&view);
        PyErr_SetString(PyExc_ValueError, "a command frame has 4 bytes");
        return NULL;
    }
    memcpy(self->command_data, view.buf, 4);
    PyBuffer_Release(&view);
    self->has_command = 1;
    Py_RETURN_NONE;
}

/* put_due(records): what the Python path pulled on a paced bus and has not taken, to take first */
static PyObject *CardLoop_put_due(CardLoop *self, PyObject *records)
{
    if (lq_put_due(&self->due, records) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* held() -> (due records in order, []): those of put_due not taken; the loop holds none after */
static PyObject *CardLoop_held(CardLoop *self, PyObject *unused)
{
    return lq_held(&self->due);
}

/* the period handed back (R_SAMPLE): (sensed values or None, powered, instant) */
static PyObject *CardLoop_handed(CardLoop *self, PyObject *unused)
{
    if (!self->hand_sensed)
        return Py_BuildValue("(OOd)", Py_None, Py_False, self->hand_instant);
    return Py_BuildValue("((dddddddd)Od)", self->hand[0], self->hand[1], self->hand[2], self->hand[3], self->hand[4],
                         self->hand[5], self->hand[6], self->hand[7], self->hand_powered ? Py_True : Py_False,
                         self->hand_instant);
}

/* the last sensed values (None: none yet), and setting them */
static PyObject *CardLoop_get_last(CardLoop *self, void *unused)
{
    if (!self->has_last)
        Py_RETURN_NONE;
    return Py_BuildValue("(ddddddddO)", self->last[0], self->last[1], self->last[2], self->last[3], self->last[4],
                         self->last[5], self->last[6], self->last[7], self->last_powered ? Py_True : Py_False);
}

static int CardLoop_set_last(CardLoop *self, PyObject *value, void *unused)
{
    if (value == NULL || value == Py_None) {
        self->has_last = 0;
        return 0;
    }
    int powered;
    if (!PyArg_ParseTuple(value, "ddddddddp", &self->last[0], &self->last[1], &self->last[2], &self->last[3],
                          &self->last[4], &self->last[5], &self->last[6], &self->last[7], &powered))
        return -1;
    self->last_powered = powered;
    self->has_last = 1;
    return 0;
}

static PyGetSetDef CardLoop_getset[] = {
    {"last", (getter)CardLoop_get_last, (setter)CardLoop_set_last, "the last sensed values and powered", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

#define MEMBER(name, type) {#name, type, offsetof(CardLoop, name), 0, NULL}
static PyMemberDef CardLoop_members[] = {
    MEMBER(integral, T_DOUBLE), MEMBER(last_reading, T_DOUBLE), MEMBER(last_instant, T_DOUBLE),
    MEMBER(counter, T_LONGLONG), MEMBER(quiet, T_LONGLONG), MEMBER(fault_bits, T_LONGLONG),
    MEMBER(out_count, T_LONGLONG), MEMBER(out_reverse, T_LONGLONG), MEMBER(out_regen, T_LONGLONG),
    MEMBER(out_limit, T_LONGLONG), MEMBER(out_saturated, T_LONGLONG), MEMBER(has_out, T_LONGLONG),
    MEMBER(words_temperature, T_LONGLONG), MEMBER(words_strain, T_LONGLONG), MEMBER(words_bus_voltage, T_LONGLONG),
    MEMBER(words_bus_current, T_LONGLONG), MEMBER(samples, T_LONGLONG), MEMBER(sensed, T_LONGLONG),
    MEMBER(amp_missing, T_LONGLONG), MEMBER(bad_frames, T_LONGLONG), MEMBER(current_samples, T_LONGLONG),
    MEMBER(voltage_samples, T_LONGLONG), MEMBER(torque_limits, T_LONGLONG), MEMBER(dropouts, T_LONGLONG),
    MEMBER(compute_s, T_DOUBLE), MEMBER(held_ns, T_LONGLONG),
    {NULL, 0, 0, 0, NULL},
};

static PyMethodDef CardLoop_methods[] = {
    {"run", (PyCFunction)(void (*)(void))CardLoop_run, METH_FASTCALL,
     "run(until_s, alive, generation, targets) -> why it returned"},
    {"rows", (PyCFunction)CardLoop_rows, METH_NOARGS, "the loop figures of the last run()"},
    {"take_command", (PyCFunction)CardLoop_take_command, METH_NOARGS, "the command frame not yet out"},
    {"handed", (PyCFunction)CardLoop_handed, METH_NOARGS, "the period handed back to Python"},
    {"put_command", (PyCFunction)CardLoop_put_command, METH_O, "the command frame the Python path sent"},
    {"put_due", (PyCFunction)CardLoop_put_due, METH_O, "paced: the records the Python path pulled, taken first"},
    {"held", (PyCFunction)CardLoop_held, METH_NOARGS, "(the records of put_due not taken, [])"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject CardLoopType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "hil.uniq._fast.CardLoop",
    .tp_basicsize = sizeof(CardLoop),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The UNIQ card's 8 kHz loop, compiled (hil/uniq/card.py builds and drives it)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)CardLoop_init,
    .tp_dealloc = (destructor)CardLoop_dealloc,
    .tp_methods = CardLoop_methods,
    .tp_members = CardLoop_members,
    .tp_getset = CardLoop_getset,
};

/* ---- the amplifier: AmpProcess.step ----------------------------------------------------------------- */

/* Why AmpLoop.run returned, beyond CardLoop's: frames for the Python path in the per-mech tail of a period
 * (AmpProcess._mech_tail resumes it) */
enum { R_TAIL = 5 };

typedef struct {
    PyObject_HEAD
    char *base;
    long index_slot;
    uint32_t tid;
    int64_t never;
    uint32_t generation;
    int extended_flag;
    long amp_gseg, mech_gseg;
    uint32_t command_id, shaft_id;
    /* the outbox: the sensed frame (amp segment) and the torque frame (mech segment) of this instant */
    struct hil_frame out[2];
    unsigned char sensed_data[SENSED_SIZE];
    unsigned char torque_data[8];
    int out_n;
    int has_sensed_out, has_torque_out;
    PyObject *error; /* hil.amplifier.AmplifierError */
    /* AmpProcess */
    int64_t period_ns, mech_period_ns, origin_ns, per_mech, watchdog;
    double period, resolver_lsb, max_velocity;
    long long index, quiet, has_command, cmd_count, cmd_flags, cmd_resolver, has_pending, has_base, shaft_frames_seen;
    double pending_t, torque_sum, last_torque, base_angle, base_velocity, base_t;
    long long periods, commands, missed_commands, bad_frames, shaft_frames, torque_frames, power_offs, powered_on;
    long long c_reverse, c_regen, c_shunt, s_powered;
    /* SegmentLink */
    long long link_frames, link_frames_seen, link_quiet, link_foreign, has_latest;
    double latest_angle, latest_velocity;
    /* PwmAmplifier */
    double current, time, bus_voltage, bus_current, temperature, shunt_energy, in_period, mean_current;
    long long powered;
    struct rl_command state, pending_cmd;
    int six;
    long pole_pairs;
    double kph, r, tau, pwm_period, counts, eps;
    struct rl_bus bus;
    int64_t held_ns;
    /* frames pulled: due now, in the lock-step order, and held for later (a fault rule's delay) */
    struct lq q;
    double resume_t, resume_woke; /* R_TAIL: the period whose per-mech tail Python runs */
    int n_rows;
    double rows[2 * BATCH][3];
    long long rows_late[2 * BATCH];
    double late_after;
} AmpLoop;

static void AmpLoop_dealloc(AmpLoop *self)
{
    Py_XDECREF(self->error);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int AmpLoop_init(AmpLoop *self, PyObject *args, PyObject *kw)
{
    static char *names[] = {"base", "index", "tid", "never", "extended_flag", "amp_gseg", "mech_gseg", "command_id",
                            "shaft_id", "sensed", "torque", "periods", "flags", "model", "bus", "error",
                            "late_after", NULL};
    unsigned long long base;
    long index;
    unsigned long tid, command_id, shaft_id;
    long long never;
    PyObject *sensed, *torque, *periods, *flags, *model, *bus, *error;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "KlkLillkkO!O!O!O!O!O!Od", names, &base, &index, &tid, &never,
                                     &self->extended_flag, &self->amp_gseg, &self->mech_gseg, &command_id, &shaft_id,
                                     &PyTuple_Type, &sensed, &PyTuple_Type, &torque, &PyTuple_Type, &periods,
                                     &PyTuple_Type, &flags, &PyTuple_Type, &model, &PyTuple_Type, &bus, &error,
                                     &self->late_after))
        return -1;
    self->base = (char *)(uintptr_t)base;
    self->index_slot = index;
    self->tid = (uint32_t)tid;
    self->never = never;
    self->command_id = (uint32_t)command_id;
    self->shaft_id = (uint32_t)shaft_id;
    memset(self->out, 0, sizeof self->out);
    unsigned long s_arb, t_arb;
    long s_flags, t_flags;
    if (!PyArg_ParseTuple(sensed, "kl", &s_arb, &s_flags) || !PyArg_ParseTuple(torque, "kl", &t_arb, &t_flags) ||
        !PyArg_ParseTuple(periods, "LLLLddd", &self->period_ns, &self->mech_period_ns, &self->origin_ns,
                          &self->watchdog, &self->period, &self->resolver_lsb, &self->max_velocity) ||
        !PyArg_ParseTuple(flags, "LLLL", &self->c_reverse, &self->c_regen, &self->c_shunt, &self->s_powered) ||
        !PyArg_ParseTuple(model, "plddddddd", &self->six, &self->pole_pairs, &self->kph, &self->r, &self->tau,
                          &self->pwm_period, &self->counts, &self->eps, &self->time) ||
        !PyArg_ParseTuple(bus, "dddddddd", &self->bus.supply_voltage, &self->bus.supply_resistance,
                          &self->bus.capacitance, &self->bus.shunt_resistance, &self->bus.bleeder, &self->bus.ambient,
                          &self->bus.thermal_resistance, &self->bus.thermal_time_constant))
        return -1;
    if (self->period_ns <= 0 || self->mech_period_ns < self->period_ns || self->mech_period_ns % self->period_ns ||
        self->counts < 255.0) {
        PyErr_SetString(PyExc_ValueError, "periods: the card's must divide the plant's; PWM counts >= 255");
        return -1;
    }
    self->per_mech = self->mech_period_ns / self->period_ns;
    self->out[0].gseg = self->amp_gseg, self->out[0].arb = (uint32_t)s_arb, self->out[0].flags = s_flags;
    self->out[0].dlc = SENSED_SIZE, self->out[0].data = self->sensed_data, self->out[0].len = SENSED_SIZE;
    self->out[1].gseg = self->mech_gseg, self->out[1].arb = (uint32_t)t_arb, self->out[1].flags = t_flags;
    self->out[1].dlc = 8, self->out[1].data = self->torque_data, self->out[1].len = 8;
    Py_INCREF(error);
    Py_XSETREF(self->error, error);
    if (api == NULL && (api = hil_native_api_import()) == NULL)
        return -1;
    return 0;
}

/* Python's int // (floor) */
static int64_t floordiv64(int64_t a, int64_t b)
{
    int64_t q = a / b;
    return (a % b != 0 && ((a < 0) != (b < 0))) ? q - 1 : q;
}

/* The frames to write at the next wait, in the order they were sent */
static int outbox(AmpLoop *a, struct hil_frame *frames)
{
    int n = 0;
    if (a->has_sensed_out)
        frames[n++] = a->out[0];
    if (a->has_torque_out)
        frames[n++] = a->out[1];
    return n;
}

/* Pull the ring as RingPort._pull does: the records due by now to ready[] in the lock-step order, the later
 * ones to later[]; the later ones now due join them. 0, or -(10 + R_FRAMES) when the order needs the
 * Python path (two due at one instant: its sort key) or too many are held: then every record pulled is
 * still in ready[]/later[] for it. */
static int amp_pull(AmpLoop *a)
{
    struct lq *q = &a->q;
    int first;
    if (q->n_ready - q->next_ready > 0) /* (not reached: the ready ones are taken before a pull) */
        return -(10 + R_FRAMES);
    if (lq_pull(api, a->base, a->index_slot, a->held_ns, q, &first) < 0)
        return -(10 + R_FRAMES);
    /* sort by t (insertion: a handful); equal t: the Python path's key decides */
    for (int i = 1; i < q->n_ready; i++) {
        struct hil_record r = q->ready[i];
        int j = i - 1;
        while (j >= 0 && q->ready[j].t > r.t) {
            q->ready[j + 1] = q->ready[j];
            j--;
        }
        q->ready[j + 1] = r;
    }
    for (int i = 1; i < q->n_ready; i++)
        if (q->ready[i].t == q->ready[i - 1].t)
            return -(10 + R_FRAMES);
    return 0;
}


/* AmpProcess._handle for a record: 0 taken, or -(10 + R_FRAMES) for a frame the Python path handles (a bad
 * one, logged there; a foreign or non-finite shaft frame), left in ready[] */
static int amp_handle(AmpLoop *a, const struct hil_record *r)
{
    if (r->gseg == a->amp_gseg) {
        if (r->arb != a->command_id || (r->flags & a->extended_flag) || r->length != 4)
            return -(10 + R_FRAMES);
        a->has_command = 1;
        a->cmd_count = r->data[0];
        a->cmd_flags = r->data[1] & (a->c_reverse | a->c_regen | a->c_shunt);
        a->cmd_resolver = (long long)r->data[2] | (long long)r->data[3] << 8;
        return 0;
    }
    if (r->gseg != a->mech_gseg || r->arb != a->shaft_id || (r->flags & a->extended_flag) || r->length != 16)
        return -(10 + R_FRAMES);
    double angle, velocity;
    memcpy(&angle, r->data, 8);
    memcpy(&velocity, r->data + 8, 8);
    if (!(isfinite(angle) && fabs(velocity) <= a->max_velocity))
        return -(10 + R_FRAMES);
    a->link_frames += 1; /* SegmentLink.accept, then latest_values: a new state */
    a->latest_angle = angle, a->latest_velocity = velocity, a->has_latest = 1;
    a->link_frames_seen = a->link_frames;
    a->link_quiet = 0;
    a->shaft_frames_seen = a->link_frames;
    a->shaft_frames += 1;
    double stamp = (double)r->t / 1e9; /* msg.timestamp, then grid_ns's round() */
    int64_t ts = (int64_t)nearbyint(stamp * 1e9);
    int64_t boundary = a->origin_ns + floordiv64(ts - a->origin_ns, a->mech_period_ns) * a->mech_period_ns;
    a->base_angle = angle, a->base_velocity = velocity, a->base_t = (double)boundary / 1e9;
    a->has_base = 1;
    return 0;
}

/* The loop `while (msg := recv_until(deadline)) is not None: self._handle(msg)`. 0 at its end, -1 (an
 * exception), or -(10 + R_FRAMES) with the frames not taken in ready[]/later[]. Paced, the clock is the
 * wall's, and a wake-up before the deadline with nothing come waits again, as python-can's recv does. */
static int amp_receive(AmpLoop *a, PyObject *alive, double deadline)
{
    int paced = !api->lockstep(a->base);
    for (;;) {
        while (a->q.next_ready < a->q.n_ready) {
            int r = amp_handle(a, &a->q.ready[a->q.next_ready]);
            if (r < 0)
                return r;
            a->q.next_ready++;
        }
        a->q.n_ready = a->q.next_ready = 0;
        if (paced)
            a->held_ns = api->now_ns(a->base);
        double now = (double)a->held_ns / 1e9;
        double timeout = deadline - now;
        uint64_t n = api->pending(a->base, a->index_slot);
        if (n || lq_due_later(&a->q, a->held_ns)) {
            int r = amp_pull(a);
            if (r < 0)
                return r;
            if (a->q.n_ready)
                continue;
        }
        if (!(timeout > 0.0))
            return 0;
        double ns = nearbyint(timeout * 1e9);
        int64_t wake = a->held_ns + (ns > 1.0 ? (int64_t)ns : 1);
        struct hil_frame frames[2];
        int nf = outbox(a, frames), written = 0;
        int r = lq_wait(api, a->base, a->tid, a->index_slot, wake, &no_later, a->never, 0, a->generation, frames, nf,
                        alive, &a->held_ns, &written);
        if (written)
            a->has_sensed_out = a->has_torque_out = 0;
        if (r == 1)
            return -(10 + R_BLOCK);
        if (r < 0)
            return -1;
        n = api->pending(a->base, a->index_slot);
        if (!n && !lq_due_later(&a->q, a->held_ns)) {
            if (paced && a->held_ns < wake)
                continue;
            return 0;
        }
        r = amp_pull(a);
        if (r < 0)
            return r;
        if (!a->q.n_ready)
            return 0;
    }
}

/* Paced, the frames go out as soon as the period has them, as the Python sends write them (lock-step, with
 * the next wait); refused by the fast path they stay for that wait, which hands them to Python. 0, or -1 with
 * an exception set. */
static int amp_send_now(AmpLoop *a)
{
    struct hil_frame frames[2];
    int n = outbox(a, frames), written = 0;
    int64_t held;
    if (lq_send_now(api, a->base, a->tid, a->index_slot, a->generation, frames, n, &held, &written) < 0)
        return -1;
    if (written)
        a->has_sensed_out = a->has_torque_out = 0;
    return 0;
}

/* PwmAmplifier.advance: the mean torque over dt, or -1 with AmplifierError set (a non-finite state) */
static int amp_advance(AmpLoop *a, double dt, double angle, double velocity, double *torque)
{
    if (!(0.0 * dt + 0.0 * angle + 0.0 * velocity == 0.0 && dt > 0.0)) {
        PyObject *value = PyFloat_FromDouble(dt);
        PyObject *msg = value == NULL ? NULL : PyUnicode_FromFormat("advance needs a finite dt > 0 and a finite "
                                                                    "angle and velocity, got %R", value);
        if (msg != NULL)
            PyErr_SetObject(a->error, msg);
        Py_XDECREF(msg);
        Py_XDECREF(value);
        return -1;
    }
    int reloaded;
    double ti, q, q2, qb;
    rl_loop(&a->current, &a->in_period, &a->state, &a->pending_cmd, dt, angle, velocity, a->six, (int)a->powered,
            a->kph, a->pole_pairs, a->r, a->tau, a->pwm_period, a->bus_voltage, a->counts, a->eps, &reloaded, &ti, &q,
            &q2, &qb);
    a->time += dt;
    a->bus_current = qb / dt;
    a->mean_current = q / dt;
    a->bus_voltage = rl_settle(a->bus_voltage, a->bus_current, &a->shunt_energy, &a->temperature, dt,
                               a->r * q2 / dt, a->state.shunt, (int)a->powered, &a->bus);
    *torque = ti / dt;
    return 0;
}

/* AmpProcess._finish(t) */
static int amp_finish(AmpLoop *a, double t)
{
    if (a->has_command) {
        a->quiet = 0;
        if (!a->powered) {
            a->powered = 1;
            a->powered_on += 1; /* logged by the Python side after the call */
        }
        double resolver_angle = (double)a->cmd_resolver * a->resolver_lsb;
        a->pending_cmd.count = a->cmd_count;
        a->pending_cmd.reverse = (a->cmd_flags & a->c_reverse) != 0;
        a->pending_cmd.sector = sector_of(electrical_angle(resolver_angle, a->pole_pairs));
        a->pending_cmd.braking = (a->cmd_flags & a->c_regen) != 0;
        a->pending_cmd.shunt = (a->cmd_flags & a->c_shunt) != 0;
        a->commands += 1;
        a->has_command = 0;
    } else {
        a->missed_commands += 1;
        a->quiet += 1;
        if (a->quiet == a->watchdog && a->powered) {
            a->powered = 0;
            a->power_offs += 1; /* logged by the Python side after the call */
        }
    }
    a->has_pending = 0;
    double angle = a->base_angle + a->base_velocity * (t - a->base_t);
    double torque;
    if (amp_advance(a, a->period, angle, a->base_velocity, &torque) < 0)
        return -1;
    a->last_torque = torque;
    a->torque_sum += torque;
    a->periods += 1;
    return 0;
}

static int pack_f(double x, unsigned char *p) { return PyFloat_Pack4(x, (char *)p, 1); }

/* link.py pack_sensed_values: the sensed frame of t */
static int amp_pack_sensed(AmpLoop *a, double angle, double velocity)
{
    unsigned char *d = a->sensed_data;
    memset(d, 0, SENSED_SIZE);
    memcpy(d, &angle, 8);
    memcpy(d + 8, &velocity, 8);
    if (pack_f(a->current, d + 16) < 0 || pack_f(a->bus_voltage, d + 20) < 0 || pack_f(a->bus_current, d + 24) < 0 ||
        pack_f(a->temperature, d + 28) < 0 || pack_f(a->last_torque, d + 32) < 0 || pack_f(a->mean_current, d + 36) < 0)
        return -1;
    d[40] = a->powered ? (unsigned char)a->s_powered : 0x00;
    a->has_sensed_out = 1;
    return 0;
}

/* run(until_s, alive, generation, sensed_targets, torque_targets) -> reason */
static PyObject *AmpLoop_run(AmpLoop *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "run(until_s, alive, generation, sensed_targets, torque_targets)");
        return NULL;
    }
    double until = args[0] == Py_None ? INFINITY : PyFloat_AsDouble(args[0]);
    PyObject *alive = args[1];
    self->generation = (uint32_t)PyLong_AsUnsignedLong(args[2]);
    if (PyErr_Occurred() || api->parse_targets(args[3], &self->out[0]) < 0 ||
        api->parse_targets(args[4], &self->out[1]) < 0)
        return NULL;
    self->n_rows = 0;
    int reason = R_BATCH;
    /* a batch ends with nothing held for later where it can: what is held goes to the Python path */
    while (self->n_rows < BATCH || (self->q.n_later && self->n_rows < 2 * BATCH)) {
        int64_t t_ns = self->origin_ns + self->index * self->period_ns;
        double t = (double)t_ns / 1e9;
        if (t >= until) {
            reason = R_UNTIL;
            break;
        }
        int r = amp_receive(self, alive, t);
        if (r == -1)
            return NULL;
        if (r < -1) {
            reason = -r - 10;
            break;
        }
        double woke = monotonic();
        if (self->has_pending && amp_finish(self, self->pending_t) < 0)
            return NULL;
        double angle = self->base_angle + self->base_velocity * (t - self->base_t);
        if (amp_pack_sensed(self, angle, self->base_velocity) < 0 || amp_send_now(self) < 0)
            return NULL;
        self->index += 1;
        if (self->index % self->per_mech == 0) {
            r = amp_receive(self, alive, t + 0.5 * self->period);
            if (r == -1)
                return NULL;
            if (r < -1) {
                self->resume_t = t, self->resume_woke = woke;
                reason = r == -(10 + R_FRAMES) ? R_TAIL : -r - 10;
                if (reason == R_BLOCK)
                    reason = R_TAIL; /* the tail's wait refused: the Python path resumes it */
                break;
            }
            if (amp_finish(self, t) < 0)
                return NULL;
            double mean = self->torque_sum / (double)self->per_mech;
            memcpy(self->torque_data, &mean, 8);
            self->has_torque_out = 1;
            self->torque_frames += 1;
            self->torque_sum = 0.0;
            if (amp_send_now(self) < 0)
                return NULL;
        } else {
            self->has_pending = 1;
            self->pending_t = t;
        }
        double done = monotonic();
        double *row = self->rows[self->n_rows];
        row[0] = t, row[1] = done - woke, row[2] = done;
        self->rows_late[self->n_rows] = (double)self->held_ns / 1e9 - t > self->late_after;
        self->n_rows += 1;
    }
    return PyLong_FromLong(reason);
}

/* held() -> (due records in order, later records): what the loop pulled and did not take, as RingPort's
 * records, for its ready queue and future heap; the loop holds none after */
static PyObject *AmpLoop_held(AmpLoop *self, PyObject *unused)
{
    return lq_held(&self->q);
}

/* take_outbox() -> (sensed data or None, torque data or None): the frames of this instant not yet out */
static PyObject *AmpLoop_take_outbox(AmpLoop *self, PyObject *unused)
{
    PyObject *s = self->has_sensed_out ? PyBytes_FromStringAndSize((const char *)self->sensed_data, SENSED_SIZE)
                                       : Py_NewRef(Py_None);
    PyObject *t = self->has_torque_out ? PyBytes_FromStringAndSize((const char *)self->torque_data, 8)
                                       : Py_NewRef(Py_None);
    if (s == NULL || t == NULL) {
        Py_XDECREF(s);
        Py_XDECREF(t);
        return NULL;
    }
    self->has_sensed_out = self->has_torque_out = 0;
    return Py_BuildValue("(NN)", s, t);
}

/* put_outbox(sensed data or None, torque data or None): the frames of this instant the Python path sent */
static PyObject *AmpLoop_put_outbox(AmpLoop *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "put_outbox(sensed, torque)");
        return NULL;
    }
    unsigned char *dest[2] = {self->sensed_data, self->torque_data};
    Py_ssize_t size[2] = {SENSED_SIZE, 8};
    int *flag[2] = {&self->has_sensed_out, &self->has_torque_out};
    for (int k = 0; k < 2; k++) {
        *flag[k] = 0;
        if (args[k] == Py_None)
            continue;
        Py_buffer view;
        if (PyObject_GetBuffer(args[k], &view, PyBUF_SIMPLE) < 0)
            return NULL;
        if (view.len != size[k]) {
            PyBuffer_Release(&view);
            PyErr_SetString(PyExc_ValueError, "put_outbox: a frame of the wrong size");
            return NULL;
        }
        memcpy(dest[k], view.buf, (size_t)view.len);
        PyBuffer_Release(&view);
        *flag[k] = 1;
    }
    Py_RETURN_NONE;
}

static PyObject *AmpLoop_rows(AmpLoop *self, PyObject *unused)
{
    return lq_rows(self->rows, self->rows_late, self->n_rows);
}

static PyObject *cmd_get(const struct rl_command *c)
{
    return Py_BuildValue("(lOlOO)", c->count, c->reverse ? Py_True : Py_False, c->sector,
                         c->braking ? Py_True : Py_False, c->shunt ? Py_True : Py_False);
}

static int cmd_set(struct rl_command *c, PyObject *value)
{
    int reverse, braking, shunt;
    if (value == NULL || !PyArg_ParseTuple(value, "lplpp", &c->count, &reverse, &c->sector, &braking, &shunt)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "a command is (count, reverse, sector, braking, shunt)");
        return -1;
    }
    if (c->sector < 0 || c->sector >= SECTORS) {
        PyErr_SetString(PyExc_ValueError, "a sector must be 0..5");
        return -1;
    }
    c->reverse = reverse, c->braking = braking, c->shunt = shunt;
    return 0;
}

static PyObject *AmpLoop_get_state(AmpLoop *self, void *unused) { return cmd_get(&self->state); }
static int AmpLoop_set_state(AmpLoop *self, PyObject *v, void *unused) { return cmd_set(&self->state, v); }
static PyObject *AmpLoop_get_pending(AmpLoop *self, void *unused) { return cmd_get(&self->pending_cmd); }
static int AmpLoop_set_pending(AmpLoop *self, PyObject *v, void *unused) { return cmd_set(&self->pending_cmd, v); }

static PyGetSetDef AmpLoop_getset[] = {
    {"state", (getter)AmpLoop_get_state, (setter)AmpLoop_set_state, "the PWM command latched", NULL},
    {"pending", (getter)AmpLoop_get_pending, (setter)AmpLoop_set_pending, "the PWM command waiting", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

#define AMEMBER(name, type) {#name, type, offsetof(AmpLoop, name), 0, NULL}
static PyMemberDef AmpLoop_members[] = {
    AMEMBER(index, T_LONGLONG), AMEMBER(quiet, T_LONGLONG), AMEMBER(has_command, T_LONGLONG),
    AMEMBER(cmd_count, T_LONGLONG), AMEMBER(cmd_flags, T_LONGLONG), AMEMBER(cmd_resolver, T_LONGLONG),
    AMEMBER(has_pending, T_LONGLONG), AMEMBER(pending_t, T_DOUBLE), AMEMBER(has_base, T_LONGLONG),
    AMEMBER(base_angle, T_DOUBLE), AMEMBER(base_velocity, T_DOUBLE), AMEMBER(base_t, T_DOUBLE),
    AMEMBER(shaft_frames_seen, T_LONGLONG), AMEMBER(torque_sum, T_DOUBLE), AMEMBER(last_torque, T_DOUBLE),
    AMEMBER(periods, T_LONGLONG), AMEMBER(commands, T_LONGLONG), AMEMBER(missed_commands, T_LONGLONG),
    AMEMBER(bad_frames, T_LONGLONG), AMEMBER(shaft_frames, T_LONGLONG), AMEMBER(torque_frames, T_LONGLONG),
    AMEMBER(power_offs, T_LONGLONG), AMEMBER(powered_on, T_LONGLONG), AMEMBER(link_frames, T_LONGLONG),
    AMEMBER(link_frames_seen, T_LONGLONG), AMEMBER(link_quiet, T_LONGLONG), AMEMBER(has_latest, T_LONGLONG),
    AMEMBER(latest_angle, T_DOUBLE), AMEMBER(latest_velocity, T_DOUBLE), AMEMBER(current, T_DOUBLE),
    AMEMBER(time, T_DOUBLE), AMEMBER(bus_voltage, T_DOUBLE), AMEMBER(bus_current, T_DOUBLE),
    AMEMBER(temperature, T_DOUBLE), AMEMBER(shunt_energy, T_DOUBLE), AMEMBER(in_period, T_DOUBLE),
    AMEMBER(mean_current, T_DOUBLE), AMEMBER(powered, T_LONGLONG), AMEMBER(held_ns, T_LONGLONG),
    AMEMBER(resume_t, T_DOUBLE), AMEMBER(resume_woke, T_DOUBLE),
    {NULL, 0, 0, 0, NULL},
};

static PyMethodDef AmpLoop_methods[] = {
    {"run", (PyCFunction)(void (*)(void))AmpLoop_run, METH_FASTCALL,
     "run(until_s, alive, generation, sensed_targets, torque_targets) -> why it returned"},
    {"rows", (PyCFunction)AmpLoop_rows, METH_NOARGS, "the loop figures of the last run()"},
    {"held", (PyCFunction)AmpLoop_held, METH_NOARGS, "the records pulled and not taken"},
    {"take_outbox", (PyCFunction)AmpLoop_take_outbox, METH_NOARGS, "the frames of this instant not yet out"},
    {"put_outbox", (PyCFunction)(void (*)(void))AmpLoop_put_outbox, METH_FASTCALL,
     "the frames of this instant the Python path sent"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject AmpLoopType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "hil.uniq._fast.AmpLoop",
    .tp_basicsize = sizeof(AmpLoop),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The UNIQ amplifier's 8 kHz loop, compiled (hil/uniq/amp_process.py builds and drives it)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)AmpLoop_init,
    .tp_dealloc = (destructor)AmpLoop_dealloc,
    .tp_methods = AmpLoop_methods,
    .tp_members = AmpLoop_members,
    .tp_getset = AmpLoop_getset,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "hil.uniq._fast", NULL, -1, NULL};

PyMODINIT_FUNC PyInit__fast(void)
{
    if (PyType_Ready(&CardLoopType) < 0 || PyType_Ready(&AmpLoopType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&CardLoopType);
    if (PyModule_AddObject(m, "CardLoop", (PyObject *)&CardLoopType) < 0) {
        Py_DECREF(&CardLoopType);
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&AmpLoopType);
    if (PyModule_AddObject(m, "AmpLoop", (PyObject *)&AmpLoopType) < 0) {
        Py_DECREF(&AmpLoopType);
        Py_DECREF(m);
        return NULL;
    }
    /* the frame layouts the loops read and write (hil/uniq/link.py, hil/plant/link.py declare them; the
     * Python side builds a loop only where they are still these) */
    if (PyModule_AddStringConstant(m, "SENSED_FORMAT", "<ddffffffB7x") < 0 ||
        PyModule_AddStringConstant(m, "COMMAND_FORMAT", "<BBH") < 0 ||
        PyModule_AddStringConstant(m, "SHAFT_FORMAT", "<dd") < 0 ||
        PyModule_AddStringConstant(m, "TORQUE_FORMAT", "<d") < 0) {
        Py_DECREF(m);
        return NULL;
    }
    PyModule_AddIntConstant(m, "BATCH", BATCH);
    PyModule_AddIntConstant(m, "DUE_MAX", LQ_MAX); /* records put_due takes at most */
    PyModule_AddIntConstant(m, "R_TAIL", R_TAIL);
    PyModule_AddIntConstant(m, "R_BATCH", R_BATCH);
    PyModule_AddIntConstant(m, "R_UNTIL", R_UNTIL);
    PyModule_AddIntConstant(m, "R_FRAMES", R_FRAMES);
    PyModule_AddIntConstant(m, "R_SAMPLE", R_SAMPLE);
    PyModule_AddIntConstant(m, "R_BLOCK", R_BLOCK);
    return m;
}
