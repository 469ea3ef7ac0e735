/* sim._cdynamics: QuadrotorModel.advance (sim/dynamics.py) for one vehicle (the scalar backend), compiled.
 *
 * The Python in sim/dynamics.py is the reference; this file does the same floating-point operations in
 * the same order, so that both give the same numbers bit for bit (tests/unit/test_cdynamics.py checks it):
 * every `a + b * c` below is written in Python's left-to-right order, the build passes -ffp-contract=off
 * (no fused multiply-add is formed) and no -ffast-math, and sin / cos / atan2 are libm's, as CPython's
 * math module calls them (atan2 through CPython's own special-value wrapper, copied below as m_atan2).
 *
 * Where the Python would raise (a zero quaternion: ZeroDivisionError; math.sin of an infinite argument:
 * ValueError), where an input is not a plain float (or a small int), or where an output is not finite,
 * advance() returns None and the caller runs the Python reference instead, which then does (or raises)
 * exactly what it always did. The motor lag's alpha = 1 - exp(-dt / tau) is computed by the Python (numpy's
 * exp) and passed in.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* The classes advance() returns (SimState, VehicleState, Vec3, Quat), set once by configure(). */
static PyTypeObject *sim_state_type, *vehicle_state_type, *vec3_type, *quat_type;

/* The model's constants, packed by QuadrotorModel._compiled_constants (sim/dynamics.py), in this order. */
enum {
    K_ALLOCATION = 0, /* 16: the rows of Eq. 7's allocation matrix, QuadrotorModel._allocation */
    K_INV_MASS = 16,  /* 1 / m of the true vehicle */
    K_INV_IXX, K_INV_IYY, K_INV_IZZ,
    K_GYRO_X, K_GYRO_Y, K_GYRO_Z, /* (Iyy - Izz)/Ixx, (Izz - Ixx)/Iyy, (Ixx - Iyy)/Izz */
    K_GRAVITY, K_OMEGA_MIN, K_OMEGA_MAX,
    K_LAG, /* 1.0 when the motor lag is on (tau > 0) */
    K_COUNT
};
/* Eq. 30's disturbance, packed by QuadrotorModel._compiled_disturbance: A of Delta_1 (3), A of Delta_2 (3),
 * frequency [rad/s], phase [rad]. */
enum { D_FREQUENCY = 6, D_PHASE = 7, D_COUNT = 8 };

/* A number as the Python arithmetic would see it: a float (or subclass), or an int small enough that every
 * product and sum of two products the Python forms of it is exact in a double (so int and float arithmetic
 * agree). Returns 0 (no error set) for anything else. */
static int
as_double(PyObject *o, double *out)
{
    if (PyFloat_Check(o)) {
        *out = PyFloat_AS_DOUBLE(o);
        return 1;
    }
    if (PyLong_CheckExact(o)) {
        int overflow;
        long v = PyLong_AsLongAndOverflow(o, &overflow);
        if (overflow || v > (1L << 26) || v < -(1L << 26))
            return 0;
        *out = (double)v;
        return 1;
    }
    return 0;
}

/* n numbers from a tuple (or list) of exactly n items. */
static int
read_numbers(PyObject *seq, Py_ssize_t n, double *out)
{
    PyObject **items;
    if (PyTuple_Check(seq) && PyTuple_GET_SIZE(seq) == n)
        items = &PyTuple_GET_ITEM(seq, 0);
    else if (PyList_Check(seq) && PyList_GET_SIZE(seq) == n)
        items = &PyList_GET_ITEM(seq, 0);
    else
        return 0;
    for (Py_ssize_t i = 0; i < n; i++)
        if (!as_double(items[i], out + i))
            return 0;
    return 1;
}

/* A flag as the Python `&` / `|` would treat it: a bool, or numpy's bool. */
static int
as_flag(PyObject *o, int *out)
{
    if (PyBool_Check(o)) {
        *out = (o == Py_True);
        return 1;
    }
    const char *name = Py_TYPE(o)->tp_name;
    if (strcmp(name, "numpy.bool") == 0 || strcmp(name, "numpy.bool_") == 0) {
        int v = PyObject_IsTrue(o);
        if (v < 0) {
            PyErr_Clear();
            return 0;
        }
        *out = v;
        return 1;
    }
    return 0;
}

/* quadrotor.backend._clip: lo if x < lo else hi if x > hi else x. */
static double
clip(double x, double lo, double hi)
{
    return x < lo ? lo : x > hi ? hi : x;
}

/* CPython's m_atan2 (Modules/mathmodule.c), which math.atan2 calls: C99's special values, then libm. */
static double
m_atan2(double y, double x)
{
    if (isnan(x) || isnan(y))
        return Py_NAN;
    if (isinf(y)) {
        if (isinf(x)) {
            if (copysign(1., x) == 1.)
                return copysign(0.25 * Py_MATH_PI, y);
            else
                return copysign(0.75 * Py_MATH_PI, y);
        }
        return copysign(0.5 * Py_MATH_PI, y);
    }
    if (isinf(x) || y == 0.) {
        if (copysign(1., x) == 1.)
            return copysign(0., y);
        else
            return copysign(Py_MATH_PI, y);
    }
    return atan2(y, x);
}

/* quadrotor.disturbance.Disturbance.accelerations: Eq. 30, Delta(t) = A sin(w t + phase), six components.
 * Returns 0 where math.sin would raise (a NaN from a non-NaN argument: an infinite one). */
static int
accelerations(const double *d, double t_s, double *out)
{
    double x = d[D_FREQUENCY] * t_s + d[D_PHASE];
    double s = sin(x);
    if (isnan(s) && !isnan(x))
        return 0;
    for (int i = 0; i < 6; i++)
        out[i] = d[i] * s;
    return 1;
}

/* sim.dynamics._stage: the time derivative of the 13 states at y + h k (one RK4 stage). forcing = (u1/m,
 * U2x/Ixx, U2y/Iyy, U2z/Izz, g, Delta_1 (3), Delta_2 (3), the three gyroscopic coefficients). */
static void
stage(const double *y, const double *k, double h, const double *f, double *out)
{
    double vx = y[3] + h * k[3], vy = y[4] + h * k[4], vz = y[5] + h * k[5];
    double qw = y[6] + h * k[6], qx = y[7] + h * k[7], qy = y[8] + h * k[8], qz = y[9] + h * k[9];
    double wx = y[10] + h * k[10], wy = y[11] + h * k[11], wz = y[12] + h * k[12];
    out[0] = vx;
    out[1] = vy;
    out[2] = vz;
    /* Eq. 1 / 11: r_dd = -g e3 + (u1/m) R e3 + Delta_1, with R e3 from the quaternion. */
    out[3] = f[0] * 2.0 * (qx * qz + qw * qy) + f[5];
    out[4] = f[0] * 2.0 * (qy * qz - qw * qx) + f[6];
    out[5] = f[0] * (1.0 - 2.0 * (qx * qx + qy * qy)) - f[4] + f[7];
    /* q_dot = q (x) (0, omega) / 2 */
    out[6] = -0.5 * (qx * wx + qy * wy + qz * wz);
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy);
    out[8] = 0.5 * (qw * wy + qz * wx - qx * wz);
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx);
    /* Eq. 4 / 12 with diagonal I: omega_dot = I^-1 (U2 - omega x I omega) + Delta_2. */
    out[10] = f[1] + f[11] * wy * wz + f[8];
    out[11] = f[2] + f[12] * wz * wx + f[9];
    out[12] = f[3] + f[13] * wx * wy + f[10];
}

/* sim.dynamics._ground (with _level_at_heading): normalise the quaternion of `new`, then the ground plane
 * z = 0, into `out`. Returns 0 where the Python would divide by a zero norm. */
static int
ground(const double *old, const double *new, const double *forcing, int on_ground, double *out, int *touching_out)
{
    double px = new[0], py = new[1], pz = new[2], vx = new[3], vy = new[4], vz = new[5];
    double qw = new[6], qx = new[7], qy = new[8], qz = new[9], wx = new[10], wy = new[11], wz = new[12];
    double norm = sqrt(qw * qw + qx * qx + qy * qy + qz * qz);
    if (norm == 0.0)
        return 0;
    double inv_norm = 1.0 / norm;
    qw = qw * inv_norm, qx = qx * inv_norm, qy = qy * inv_norm, qz = qz * inv_norm;
    double ox = old[0], oy = old[1], ow = old[6], oqx = old[7], oqy = old[8], oqz = old[9];
    double body_z_up = 1.0 - 2.0 * (oqx * oqx + oqy * oqy);
    int resting = on_ground && (forcing[0] * body_z_up - forcing[4] + forcing[7] <= 0.0);
    int touching = resting || (pz <= 0.0);
    *touching_out = touching;
    if (!touching) {
        double flat[13] = {px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz};
        memcpy(out, flat, sizeof flat);
        return 1;
    }
    double zero = 0.0 * px;
    /* _level_at_heading: the level attitude with the heading of the old q (Z-X-Y yaw = atan2(-R12, R22)). */
    double yaw = m_atan2(-2.0 * (oqx * oqy - ow * oqz), 1.0 - 2.0 * (oqx * oqx + oqz * oqz));
    double level_zero = 0.0 * yaw;
    double lw = cos(0.5 * yaw), lx = level_zero, ly = level_zero, lz = sin(0.5 * yaw);
    out[0] = resting ? ox : px;
    out[1] = resting ? oy : py;
    out[2] = touching ? zero : pz;
    out[3] = touching ? zero : vx;
    out[4] = touching ? zero : vy;
    out[5] = touching ? zero : vz;
    out[6] = resting ? lw : qw;
    out[7] = resting ? lx : qx;
    out[8] = resting ? ly : qy;
    out[9] = resting ? lz : qz;
    out[10] = touching ? zero : wx;
    out[11] = touching ? zero : wy;
    out[12] = touching ? zero : wz;
    return 1;
}

/* QuadrotorModel.wrench then the held part of the forcing: Eq. 6, 7, (u1/m, U2/I, g). */
static void
held_forcing(const double *c, const double *rotors, double *held)
{
    double s1 = rotors[0] * rotors[0], s2 = rotors[1] * rotors[1], s3 = rotors[2] * rotors[2];
    double s4 = rotors[3] * rotors[3];
    double w[4];
    for (int r = 0; r < 4; r++) {
        const double *m = c + K_ALLOCATION + 4 * r;
        w[r] = m[0] * s1 + m[1] * s2 + m[2] * s3 + m[3] * s4;
    }
    held[0] = w[0] * c[K_INV_MASS];
    held[1] = w[1] * c[K_INV_IXX];
    held[2] = w[2] * c[K_INV_IYY];
    held[3] = w[3] * c[K_INV_IZZ];
    held[4] = c[K_GRAVITY];
}

static PyObject *
new_named(PyTypeObject *type, Py_ssize_t n, const double *values)
{
    /* A NamedTuple as tuple.__new__(type, ...) makes it: tp_alloc, then the items. */
    PyObject *o = type == &PyTuple_Type ? PyTuple_New(n) : type->tp_alloc(type, n);
    if (o == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = PyFloat_FromDouble(values[i]);
        if (v == NULL) {
            Py_DECREF(o);
            return NULL;
        }
        PyTuple_SET_ITEM(o, i, v);
    }
    return o;
}

static PyObject *
pack(PyTypeObject *type, Py_ssize_t n, PyObject **items)
{
    for (Py_ssize_t i = 0; i < n; i++)
        if (items[i] == NULL) {
            for (Py_ssize_t j = 0; j < n; j++)
                Py_XDECREF(items[j]);
            return NULL;
        }
    PyObject *o = type->tp_alloc(type, n);
    if (o == NULL) {
        for (Py_ssize_t j = 0; j < n; j++)
            Py_DECREF(items[j]);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++)
        PyTuple_SET_ITEM(o, i, items[i]);
    return o;
}

/* advance(state, rotor_command, t_s, steps, dt_s, alpha, constants, disturbance) -> SimState or None.
 * QuadrotorModel.advance's loop (sim/dynamics.py): `steps` RK4 steps of dt_s with the command held. */
static PyObject *
cd_advance(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "advance() takes 8 arguments");
        return NULL;
    }
    if (sim_state_type == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "sim._cdynamics.configure() was not called");
        return NULL;
    }
    PyObject *state = args[0], *constants = args[6], *disturbance = args[7];
    if (!PyBytes_Check(constants) || PyBytes_GET_SIZE(constants) != K_COUNT * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_TypeError, "advance(): constants must be the packed model constants");
        return NULL;
    }
    if (disturbance != Py_None
        && (!PyBytes_Check(disturbance) || PyBytes_GET_SIZE(disturbance) != D_COUNT * (Py_ssize_t)sizeof(double))) {
        PyErr_SetString(PyExc_TypeError, "advance(): disturbance must be None or the packed disturbance");
        return NULL;
    }
    double c[K_COUNT], d[D_COUNT];
    memcpy(c, PyBytes_AS_STRING(constants), sizeof c);
    int disturbed = disturbance != Py_None;
    if (disturbed)
        memcpy(d, PyBytes_AS_STRING(disturbance), sizeof d);

    /* The inputs; anything the Python would treat otherwise than as plain numbers is left to it. */
    double t_s, dt_s, alpha, command[4], rotors[4], y[13];
    int on_ground;
    if (!PyLong_CheckExact(args[3]))
        Py_RETURN_NONE;
    long steps = PyLong_AsLong(args[3]);
    if (steps == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    if (steps < 1 || !as_double(args[2], &t_s) || !as_double(args[4], &dt_s) || !as_double(args[5], &alpha)
        || !read_numbers(args[1], 4, command))
        Py_RETURN_NONE;
    if (!PyTuple_Check(state) || PyTuple_GET_SIZE(state) != 3)
        Py_RETURN_NONE;
    PyObject *vehicle = PyTuple_GET_ITEM(state, 0);
    if (!read_numbers(PyTuple_GET_ITEM(state, 1), 4, rotors) || !as_flag(PyTuple_GET_ITEM(state, 2), &on_ground))
        Py_RETURN_NONE;
    if (!PyTuple_Check(vehicle) || PyTuple_GET_SIZE(vehicle) != 4 || !read_numbers(PyTuple_GET_ITEM(vehicle, 0), 3, y)
        || !read_numbers(PyTuple_GET_ITEM(vehicle, 1), 3, y + 3) || !read_numbers(PyTuple_GET_ITEM(vehicle, 2), 4, y + 6)
        || !read_numbers(PyTuple_GET_ITEM(vehicle, 3), 3, y + 10))
        Py_RETURN_NONE;

    /* The rotor range: each command clipped to [Omega_min, Omega_max]. */
    double lo = c[K_OMEGA_MIN], hi = c[K_OMEGA_MAX];
    double n[4];
    for (int i = 0; i < 4; i++)
        n[i] = clip(command[i], lo, hi);
    int lag = c[K_LAG] != 0.0;
    double h = dt_s;
    double held[5];
    int have_held = 0;
    double end_t = 0.0, end_delta[6];
    int have_end = 0; /* end_t is None in the Python until the first disturbed step */
    double forcing0[14], forcing1[14], forcing2[14];
    for (long j = 0; j < steps; j++) {
        if (lag) { /* first-order motor lag, exact when held */
            for (int i = 0; i < 4; i++)
                rotors[i] = rotors[i] + alpha * (n[i] - rotors[i]);
        }
        else if (!have_held)
            memcpy(rotors, n, sizeof n);
        if (lag || !have_held) {
            held_forcing(c, rotors, held);
            have_held = 1;
        }
        memcpy(forcing0, held, sizeof held);
        forcing0[11] = c[K_GYRO_X], forcing0[12] = c[K_GYRO_Y], forcing0[13] = c[K_GYRO_Z];
        if (disturbed) { /* Eq. 30 at the start, middle and end of the step */
            double t = t_s + (double)j * dt_s;
            if (have_end && t == end_t)
                memcpy(forcing0 + 5, end_delta, sizeof end_delta);
            else if (!accelerations(d, t, forcing0 + 5))
                Py_RETURN_NONE;
            memcpy(forcing1, forcing0, sizeof forcing0);
            if (!accelerations(d, t + 0.5 * h, forcing1 + 5))
                Py_RETURN_NONE;
            end_t = t + h;
            have_end = 1;
            if (!accelerations(d, end_t, end_delta))
                Py_RETURN_NONE;
            memcpy(forcing2, forcing0, sizeof forcing0);
            memcpy(forcing2 + 5, end_delta, sizeof end_delta);
        }
        else {
            for (int i = 5; i < 11; i++)
                forcing0[i] = 0.0;
            memcpy(forcing1, forcing0, sizeof forcing0);
            memcpy(forcing2, forcing0, sizeof forcing0);
        }
        /* sim.dynamics._stage four times, then _rk4_sum: y + h/6 (k1 + k4) + h/3 (k2 + k3). */
        static const double zero13[13] = {0.0};
        double k1[13], k2[13], k3[13], k4[13], next[13];
        stage(y, zero13, 0.0, forcing0, k1);
        stage(y, k1, 0.5 * h, forcing1, k2);
        stage(y, k2, 0.5 * h, forcing1, k3);
        stage(y, k3, h, forcing2, k4);
        double h6 = h / 6.0, h3 = h / 3.0;
        for (int i = 0; i < 13; i++)
            next[i] = y[i] + h6 * (k1[i] + k4[i]) + h3 * (k2[i] + k3[i]);
        double grounded[13];
        if (!ground(y, next, forcing0, on_ground, grounded, &on_ground))
            Py_RETURN_NONE;
        memcpy(y, grounded, sizeof grounded);
    }
    for (int i = 0; i < 13; i++)
        if (!isfinite(y[i]))
            Py_RETURN_NONE;
    for (int i = 0; i < 4; i++)
        if (!isfinite(rotors[i]))
            Py_RETURN_NONE;

    PyObject *parts[4] = {new_named(vec3_type, 3, y), new_named(vec3_type, 3, y + 3), new_named(quat_type, 4, y + 6),
                          new_named(vec3_type, 3, y + 10)};
    PyObject *out[3] = {pack(vehicle_state_type, 4, parts), new_named(&PyTuple_Type, 4, rotors),
                        Py_NewRef(on_ground ? Py_True : Py_False)};
    return pack(sim_state_type, 3, out);
}

static int
check_named(PyObject *o)
{
    if (!PyType_Check(o) || !PyType_IsSubtype((PyTypeObject *)o, &PyTuple_Type)
        || ((PyTypeObject *)o)->tp_basicsize != PyTuple_Type.tp_basicsize
        || ((PyTypeObject *)o)->tp_itemsize != PyTuple_Type.tp_itemsize) {
        PyErr_SetString(PyExc_TypeError, "configure() takes NamedTuple classes (tuple subclasses without slots)");
        return 0;
    }
    return 1;
}

/* configure(SimState, VehicleState, Vec3, Quat): the classes advance() builds its result of. */
static PyObject *
cd_configure(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "configure() takes 4 arguments");
        return NULL;
    }
    for (int i = 0; i < 4; i++)
        if (!check_named(args[i]))
            return NULL;
    PyTypeObject **slots[4] = {&sim_state_type, &vehicle_state_type, &vec3_type, &quat_type};
    for (int i = 0; i < 4; i++) {
        Py_INCREF(args[i]);
        Py_XSETREF(*slots[i], (PyTypeObject *)args[i]);
    }
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"advance", (PyCFunction)(void (*)(void))cd_advance, METH_FASTCALL,
     "advance(state, rotor_command, t_s, steps, dt_s, alpha, constants, disturbance) -> SimState or None\n\n"
     "QuadrotorModel.advance for one vehicle, bit for bit; None where the Python reference must run."},
    {"configure", (PyCFunction)(void (*)(void))cd_configure, METH_FASTCALL,
     "configure(SimState, VehicleState, Vec3, Quat): the classes of advance()'s result."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "sim._cdynamics",
    "The vehicle's physics step (sim.dynamics.QuadrotorModel.advance) compiled, bit for bit with the Python.",
    -1, methods,
};

PyMODINIT_FUNC
PyInit__cdynamics(void)
{
    PyObject *m = PyModule_Create(&module_def);
    if (m == NULL)
        return NULL;
    if (PyModule_AddIntConstant(m, "CONSTANTS", K_COUNT) < 0 || PyModule_AddIntConstant(m, "DISTURBANCE", D_COUNT) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
