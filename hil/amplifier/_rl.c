/* The compiled hot path of hil/amplifier/amplifier.py: PwmAmplifier.advance's loop over the switching
 * sub-intervals of one step, with rl.py's closed forms and commutation.py's sector and pair factor
 * (advance), and the bus and temperature update after it (settle).
 *
 * It is the Python loop written again operation for operation, in the same order, so it gives the
 * same doubles bit for bit (tests/amplifier/test_rl_native.py): the same libm exp and log, Python's
 * float % and // restated (pymod, pyfloordiv), and no contraction of a * b + c into one fused
 * multiply-add (setup.py builds it with -ffp-contract=off). Every constant comes in as an argument
 * from the Python side, which declares it. HIL_PURE_PYTHON=1 selects the Python loop.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define PHASES 3
#define SECTORS 6
#define TWO_PI (2.0 * M_PI)

static const int SECTOR_PAIRS[SECTORS][2] = {{0, 1}, {0, 2}, {1, 2}, {1, 0}, {2, 0}, {2, 1}};

/* Python's float % (the result has the divisor's sign) */
static double pymod(double vx, double wx)
{
    double mod = fmod(vx, wx);
    if (mod) {
        if ((wx < 0) != (mod < 0))
            mod += wx;
    } else {
        mod = copysign(0.0, wx);
    }
    return mod;
}

/* Python's float // */
static double pyfloordiv(double vx, double wx)
{
    double mod = fmod(vx, wx);
    double div = (vx - mod) / wx;
    double floordiv;
    if (mod) {
        if ((wx < 0) != (mod < 0))
            div -= 1.0;
    }
    if (div) {
        floordiv = floor(div);
        if (div - floordiv > 0.5)
            floordiv += 1.0;
    } else {
        floordiv = copysign(0.0, vx / wx);
    }
    return floordiv;
}

/* commutation.py */
static const double FLAT_START = M_PI / 6.0;
static const double SECTOR_WIDTH = TWO_PI / SECTORS;
static const double RAD_TO_DEG = 180.0 / M_PI; /* math.degrees */

static double electrical_angle(double motor_angle, long pole_pairs)
{
    return pymod((double)pole_pairs * motor_angle + 0.0, TWO_PI);
}

static long sector_of(double theta_e)
{
    long s = (long)pyfloordiv(pymod(theta_e - FLAT_START, TWO_PI), SECTOR_WIDTH);
    return s % SECTORS;
}

static double phase_shape(double x)
{
    double d = RAD_TO_DEG * pymod(x, TWO_PI);
    if (d < 30.0)
        return d / 30.0;
    if (d < 150.0)
        return 1.0;
    if (d < 210.0)
        return (180.0 - d) / 30.0;
    if (d < 330.0)
        return -1.0;
    return (d - 360.0) / 30.0;
}

static double pair_factor(long sec, double theta_e)
{
    if (pymod(theta_e - FLAT_START - (double)sec * SECTOR_WIDTH, TWO_PI) < SECTOR_WIDTH)
        return 2.0;
    const double step = TWO_PI / PHASES;
    int hi = SECTOR_PAIRS[sec][0], lo = SECTOR_PAIRS[sec][1];
    return phase_shape(theta_e - (double)hi * step) - phase_shape(theta_e - (double)lo * step);
}

/* rl.py */
struct seg {
    double i, q, q2, qb;
};

static void linear(double i0, double i_inf, double dt, double tau, double *i_end, double *q, double *q2)
{
    double x = exp(-dt / tau);
    double d = i0 - i_inf;
    double one_x = 1.0 - x;
    *i_end = i_inf + d * x;
    *q = i_inf * dt + d * tau * one_x;
    *q2 = i_inf * i_inf * dt + 2.0 * i_inf * d * tau * one_x + 0.5 * d * d * tau * (1.0 - x * x);
}

static struct seg on_state(double i0, double u, double e, double dt, double r, double tau, double v_bus)
{
    struct seg s;
    linear(i0, (u - e) / r, dt, tau, &s.i, &s.q, &s.q2);
    s.qb = u ? s.q * u / v_bus : 0.0;
    return s;
}

static struct seg diode_state(double i, double u_pos, double u_neg, double e, double dt, double r, double tau,
                              double v_bus)
{
    struct seg s = {0.0, 0.0, 0.0, 0.0};
    double left = dt;
    for (int n = 0; n < 3; n++) {
        double u;
        if (i > 0.0)
            u = u_pos;
        else if (i < 0.0)
            u = u_neg;
        else if (e < u_pos)
            u = u_pos;
        else if (e > u_neg)
            u = u_neg;
        else {
            s.i = 0.0;
            return s;
        }
        double i_inf = (u - e) / r;
        double h = left;
        int crossing = i != 0.0 && i_inf != 0.0 && (i > 0.0) != (i_inf > 0.0);
        if (crossing) {
            double t0 = tau * log((i - i_inf) / -i_inf);
            crossing = t0 < left;
            if (crossing)
                h = t0;
        }
        double i_end, dq, dq2;
        linear(i, i_inf, h, tau, &i_end, &dq, &dq2);
        s.q += dq;
        s.q2 += dq2;
        if (u)
            s.qb += dq * u / v_bus;
        left -= h;
        i = crossing ? 0.0 : i_end;
        if (!crossing || left <= 0.0) {
            s.i = i;
            return s;
        }
    }
    s.i = i;
    return s;
}

/* advance(i, in_period, state, pending, dt, motor_angle, motor_velocity, six, powered, k_phase, pole_pairs,
 *         r, tau, period, v_bus, counts, eps, trace, time): amplifier.py's _advance_loop, whose signature
 * it shares; state and pending are (count, reverse, sector, braking, shunt) tuples; it does not trace
 * (trace must be None, time is unused).
 * -> (i, in_period, state, torque impulse, q, q2, qb) */
static PyObject *rl_advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 19 || args[17] != Py_None || !PyTuple_Check(args[2]) || PyTuple_GET_SIZE(args[2]) != 5 || !PyTuple_Check(args[3]) ||
        PyTuple_GET_SIZE(args[3]) != 5) {
        PyErr_SetString(PyExc_TypeError, "advance(i, in_period, state, pending, dt, motor_angle, motor_velocity, "
                                         "six, powered, k_phase, pole_pairs, r, tau, period, v_bus, counts, eps, "
                                         "None, time)");
        return NULL;
    }
    double i = PyFloat_AsDouble(args[0]);
    double in_period = PyFloat_AsDouble(args[1]);
    PyObject *state = args[2], *pending = args[3];
    double dt = PyFloat_AsDouble(args[4]);
    double motor_angle = PyFloat_AsDouble(args[5]);
    double motor_velocity = PyFloat_AsDouble(args[6]);
    int six = PyObject_IsTrue(args[7]);
    int powered = PyObject_IsTrue(args[8]);
    double kph = PyFloat_AsDouble(args[9]);
    long pp = PyLong_AsLong(args[10]);
    double r = PyFloat_AsDouble(args[11]);
    double tau = PyFloat_AsDouble(args[12]);
    double period = PyFloat_AsDouble(args[13]);
    double v_bus = PyFloat_AsDouble(args[14]);
    double counts = PyFloat_AsDouble(args[15]);
    double eps = PyFloat_AsDouble(args[16]);
    long count = PyLong_AsLong(PyTuple_GET_ITEM(state, 0));
    int reverse = PyObject_IsTrue(PyTuple_GET_ITEM(state, 1));
    long sector = PyLong_AsLong(PyTuple_GET_ITEM(state, 2));
    int braking = PyObject_IsTrue(PyTuple_GET_ITEM(state, 3));
    long p_count = PyLong_AsLong(PyTuple_GET_ITEM(pending, 0));
    int p_reverse = PyObject_IsTrue(PyTuple_GET_ITEM(pending, 1));
    long p_sector = PyLong_AsLong(PyTuple_GET_ITEM(pending, 2));
    int p_braking = PyObject_IsTrue(PyTuple_GET_ITEM(pending, 3));
    if (PyErr_Occurred() || six < 0 || powered < 0 || reverse < 0 || braking < 0 || p_reverse < 0 || p_braking < 0)
        return NULL;
    if (sector < 0 || sector >= SECTORS || p_sector < 0 || p_sector >= SECTORS) {
        PyErr_SetString(PyExc_ValueError, "advance: a sector must be 0..5");
        return NULL;
    }
    int reloaded = 0; /* the state became the pending tuple (the same object goes back) */
    double torque_impulse = 0.0, q_sum = 0.0, q2_sum = 0.0, qb_sum = 0.0;
    double t = 0.0;
    while (dt - t > eps) {
        if (in_period >= period - eps) {
            in_period = 0.0;
            count = p_count, reverse = p_reverse, sector = p_sector, braking = p_braking;
            reloaded = 1;
        }
        double t_on = (double)count * period / counts;
        int on = in_period < t_on - eps;
        double h = (on ? t_on : period) - in_period;
        if (h > dt - t)
            h = dt - t;
        double k = 0.0;
        if (six) {
            double theta_e = electrical_angle(motor_angle + motor_velocity * (t + 0.5 * h), pp);
            k = kph * pair_factor(powered ? sector : sector_of(theta_e), theta_e);
        }
        double e = k * motor_velocity;
        struct seg s;
        if (!powered || (on && braking))
            s = on_state(i, 0.0, e, h, r, tau, v_bus);
        else if (on)
            s = on_state(i, reverse ? -v_bus : v_bus, e, h, r, tau, v_bus);
        else if (braking)
            s = diode_state(i, -v_bus, v_bus, e, h, r, tau, v_bus);
        else if (reverse)
            s = diode_state(i, -v_bus, 0.0, e, h, r, tau, v_bus);
        else
            s = diode_state(i, 0.0, v_bus, e, h, r, tau, v_bus);
        i = s.i;
        torque_impulse += k * s.q;
        q_sum += s.q;
        q2_sum += s.q2;
        qb_sum += s.qb;
        t += h;
        in_period += h;
    }
    return Py_BuildValue("(ddOdddd)", i, in_period, reloaded ? pending : state, torque_impulse, q_sum, q2_sum,
                         qb_sum);
}

/* amplifier.py's _rc */
static double rc(double v0, double dt, double g_load, double bus_current, int with_supply, double supply_voltage,
                 double supply_resistance, double capacitance)
{
    double g = g_load + (with_supply ? 1.0 / supply_resistance : 0.0);
    double source = (with_supply ? supply_voltage / supply_resistance : 0.0) - bus_current;
    if (g == 0.0)
        return v0 + source * dt / capacitance;
    double v_inf = source / g;
    return v_inf + (v0 - v_inf) * exp(-dt * g / capacitance);
}

/* settle(v0, bus_current, shunt_energy, temperature, dt, copper_power, shunt, powered, supply_voltage,
 *        supply_resistance, capacitance, shunt_resistance, bleeder, ambient, thermal_resistance,
 *        thermal_time_constant) -> (bus voltage, shunt energy, temperature): amplifier.py's _settle */
static PyObject *rl_settle(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 16) {
        PyErr_SetString(PyExc_TypeError, "settle(v0, bus_current, shunt_energy, temperature, dt, copper_power, "
                                         "shunt, powered, supply_voltage, supply_resistance, capacitance, "
                                         "shunt_resistance, bleeder, ambient, thermal_resistance, "
                                         "thermal_time_constant)");
        return NULL;
    }
    double v0 = PyFloat_AsDouble(args[0]);
    double bus_current = PyFloat_AsDouble(args[1]);
    double shunt_energy = PyFloat_AsDouble(args[2]);
    double temperature = PyFloat_AsDouble(args[3]);
    double dt = PyFloat_AsDouble(args[4]);
    double copper_power = PyFloat_AsDouble(args[5]);
    int shunt = PyObject_IsTrue(args[6]);
    int powered = PyObject_IsTrue(args[7]);
    double supply_voltage = PyFloat_AsDouble(args[8]);
    double supply_resistance = PyFloat_AsDouble(args[9]);
    double capacitance = PyFloat_AsDouble(args[10]);
    double shunt_resistance = PyFloat_AsDouble(args[11]);
    double bleeder = PyFloat_AsDouble(args[12]);
    double ambient = PyFloat_AsDouble(args[13]);
    double thermal_resistance = PyFloat_AsDouble(args[14]);
    double thermal_time_constant = PyFloat_AsDouble(args[15]);
    if (PyErr_Occurred() || shunt < 0 || powered < 0)
        return NULL;
    double g_load = ((shunt && powered) ? 1.0 / shunt_resistance : 0.0) + (powered ? 0.0 : 1.0 / bleeder);
    double v_end = rc(v0, dt, g_load, bus_current, powered, supply_voltage, supply_resistance, capacitance);
    if (powered && v_end > supply_voltage)
        v_end = rc(v0, dt, g_load, bus_current, 0, supply_voltage, supply_resistance, capacitance);
    if (shunt && powered) {
        double v_mean = 0.5 * (v0 + v_end);
        shunt_energy += v_mean * v_mean / shunt_resistance * dt;
    }
    double t_inf = ambient + copper_power * thermal_resistance;
    temperature = t_inf + (temperature - t_inf) * exp(-dt / thermal_time_constant);
    return Py_BuildValue("(ddd)", v_end > 0.0 ? v_end : 0.0, shunt_energy, temperature);
}

static PyMethodDef methods[] = {
    {"settle", (PyCFunction)(void (*)(void))rl_settle, METH_FASTCALL,
     "settle(...) -> (bus voltage, shunt energy, temperature): the bus and the temperature over one advance"},
    {"advance", (PyCFunction)(void (*)(void))rl_advance, METH_FASTCALL,
     "advance(...) -> (i, in_period, state, torque impulse, q, q2, qb): PwmAmplifier.advance's loop"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "hil.amplifier._rl",
                                    "the compiled switching-interval loop of hil.amplifier", -1, methods};

PyMODINIT_FUNC PyInit__rl(void) { return PyModule_Create(&module); }
