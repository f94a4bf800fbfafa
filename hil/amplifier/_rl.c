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

#include "_rl_core.h"

/* advance(i, in_period, state, pending, dt, motor_angle, motor_velocity, six, powered, k_phase, pole_pairs,
 *         r, tau, period, v_bus, counts, eps, trace, time): amplifier.py's _advance_loop, whose signature
 * it shares; state and pending are (count, reverse, sector, braking, shunt) tuples; it does not trace
 * (trace must be None, time is unused).
 * -> (i, in_period, state, torque impulse, q, q2, qb) */
static PyObject *py_advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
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
    struct rl_command st = {count, reverse, sector, braking, 0};
    const struct rl_command pend = {p_count, p_reverse, p_sector, p_braking, 0};
    int reloaded = 0; /* the state became the pending tuple (the same object goes back) */
    double torque_impulse, q_sum, q2_sum, qb_sum;
    rl_loop(&i, &in_period, &st, &pend, dt, motor_angle, motor_velocity, six, powered, kph, pp, r, tau, period, v_bus,
            counts, eps, &reloaded, &torque_impulse, &q_sum, &q2_sum, &qb_sum);
    return Py_BuildValue("(ddOdddd)", i, in_period, reloaded ? pending : state, torque_impulse, q_sum, q2_sum,
                         qb_sum);
}

/* settle(v0, bus_current, shunt_energy, temperature, dt, copper_power, shunt, powered, supply_voltage,
 *        supply_resistance, capacitance, shunt_resistance, bleeder, ambient, thermal_resistance,
 *        thermal_time_constant) -> (bus voltage, shunt energy, temperature): amplifier.py's _settle */
static PyObject *py_settle(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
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
    const struct rl_bus bus = {supply_voltage, supply_resistance, capacitance, shunt_resistance, bleeder, ambient,
                               thermal_resistance, thermal_time_constant};
    double v_end = rl_settle(v0, bus_current, &shunt_energy, &temperature, dt, copper_power, shunt, powered, &bus);
    return Py_BuildValue("(ddd)", v_end, shunt_energy, temperature);
}

static PyMethodDef methods[] = {
    {"settle", (PyCFunction)(void (*)(void))py_settle, METH_FASTCALL,
     "settle(...) -> (bus voltage, shunt energy, temperature): the bus and the temperature over one advance"},
    {"advance", (PyCFunction)(void (*)(void))py_advance, METH_FASTCALL,
     "advance(...) -> (i, in_period, state, torque impulse, q, q2, qb): PwmAmplifier.advance's loop"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "hil.amplifier._rl",
                                    "the compiled switching-interval loop of hil.amplifier", -1, methods};

PyMODINIT_FUNC PyInit__rl(void) { return PyModule_Create(&module); }
