/* The switching-interval model of hil/amplifier/amplifier.py in C, for the two extensions that run it:
 * hil/amplifier/_rl.c (PwmAmplifier.advance's loop and settle, called from Python) and hil/uniq/_fast.c
 * (the UNIQ amplifier's whole card period). One copy of the operations, in the Python path's order
 * (hil/amplifier/_rl.c says how they stay bit for bit the same).
 */
#ifndef HIL_RL_CORE_H
#define HIL_RL_CORE_H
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

/* a PWM command latched (state) or waiting for the next PWM period (pending): amplifier.py's Command */
struct rl_command {
    long count;
    int reverse;
    long sector;
    int braking;
    int shunt;
};

/* amplifier.py's _advance_loop without a trace: the end current and PWM clock in *i and *in_period, the
 * state reloaded from pending at each PWM period start (*reloaded: it was), the integrals of the torque
 * factor times current, of the current, its square and the bus current */
static void rl_loop(double *i_io, double *in_period_io, struct rl_command *state, const struct rl_command *pending,
                    double dt, double motor_angle, double motor_velocity, int six, int powered, double kph, long pp,
                    double r, double tau, double period, double v_bus, double counts, double eps, int *reloaded,
                    double *torque_impulse_out, double *q_out, double *q2_out, double *qb_out)
{
    double i = *i_io, in_period = *in_period_io;
    long count = state->count, sector = state->sector;
    int reverse = state->reverse, braking = state->braking;
    double torque_impulse = 0.0, q_sum = 0.0, q2_sum = 0.0, qb_sum = 0.0;
    double t = 0.0;
    *reloaded = 0;
    while (dt - t > eps) {
        if (in_period >= period - eps) {
            in_period = 0.0;
            *state = *pending;
            count = pending->count, reverse = pending->reverse, sector = pending->sector, braking = pending->braking;
            *reloaded = 1;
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
    *i_io = i, *in_period_io = in_period;
    *torque_impulse_out = torque_impulse, *q_out = q_sum, *q2_out = q2_sum, *qb_out = qb_sum;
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

/* the bus and motor constants of settle (amplifier.py's _settle_constants, in its order) */
struct rl_bus {
    double supply_voltage, supply_resistance, capacitance, shunt_resistance, bleeder, ambient, thermal_resistance,
        thermal_time_constant;
};

/* amplifier.py's _settle: the bus voltage returned, *shunt_energy and *temperature updated */
static double rl_settle(double v0, double bus_current, double *shunt_energy, double *temperature, double dt,
                        double copper_power, int shunt, int powered, const struct rl_bus *b)
{
    double g_load = ((shunt && powered) ? 1.0 / b->shunt_resistance : 0.0) + (powered ? 0.0 : 1.0 / b->bleeder);
    double v_end = rc(v0, dt, g_load, bus_current, powered, b->supply_voltage, b->supply_resistance, b->capacitance);
    if (powered && v_end > b->supply_voltage)
        v_end = rc(v0, dt, g_load, bus_current, 0, b->supply_voltage, b->supply_resistance, b->capacitance);
    if (shunt && powered) {
        double v_mean = 0.5 * (v0 + v_end);
        *shunt_energy += v_mean * v_mean / b->shunt_resistance * dt;
    }
    double t_inf = b->ambient + copper_power * b->thermal_resistance;
    *temperature = t_inf + (*temperature - t_inf) * exp(-dt / b->thermal_time_constant);
    return v_end > 0.0 ? v_end : 0.0;
}

#endif
