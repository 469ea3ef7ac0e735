/* fcu.core._cmixer: Mixer.mix (fcu/core/mixer.py) for one vehicle (the scalar backend), compiled.
 *
 * The Python in fcu/core/mixer.py is the reference; this file does the same floating-point operations in
 * the same order, so both give the same rotor command bit for bit (tests/unit/test_cmixer.py checks it).
 * Built with -ffp-contract=off (no fused multiply-add) and no -ffast-math (setup.py). Python's builtin
 * max / min (the scalar backend's max_of / min_of) are mirrored as they compare: the first item kept unless
 * a later one is strictly greater (smaller). Where an input is not a plain number or an output is not
 * finite, mix() returns None and the caller runs the Python reference instead.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

static PyTypeObject *rotor_command_type; /* fcu.core.mixer.RotorCommand, set by configure() */

/* The mixer's constants, packed by Mixer._compiled_constants (fcu/core/mixer.py), in this order. */
enum {
    K_INVERSE = 0,  /* 16: the rows of Eq. 7's inverse allocation matrix, Mixer._inverse */
    K_SQ_MIN = 16,  /* Omega_min^2 [rad^2/s^2] */
    K_SQ_MAX,       /* Omega_max^2 */
    K_DESATURATE,   /* 1.0 in mode "desaturate", 0.0 in "clip" */
    K_COUNT
};

/* A number as the Python arithmetic would see it: a float (or subclass), or an int small enough to be
 * exact in a double whatever the Python multiplies it by. Returns 0 (no error set) for anything else. */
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

/* quadrotor.backend._clip: lo if x < lo else hi if x > hi else x. */
static double
clip(double x, double lo, double hi)
{
    return x < lo ? lo : x > hi ? hi : x;
}

/* The scalar backend's signed_sqrt: math.copysign(math.sqrt(math.fabs(x)), x). */
static double
signed_sqrt(double x)
{
    return copysign(sqrt(fabs(x)), x);
}

/* Builtin max / min over four floats, as they compare (the first of equals kept, NaN never taken later). */
static double
max_of(const double *v)
{
    double m = v[0];
    for (int i = 1; i < 4; i++)
        if (v[i] > m)
            m = v[i];
    return m;
}

static double
min_of(const double *v)
{
    double m = v[0];
    for (int i = 1; i < 4; i++)
        if (v[i] < m)
            m = v[i];
    return m;
}

/* Mixer._desaturate: steps 1-3 of fcu/core/mixer.py's docstring, on Omega^2 [rad^2/s^2]. */
static void
desaturate(double collective, const double *roll_pitch, const double *yaw, double lo, double hi, double *out)
{
    double width = hi - lo;
    double top = max_of(roll_pitch), bottom = min_of(roll_pitch);
    double spread = top - bottom;
    double scale = spread > width ? width / spread : 1.0; /* 1. roll/pitch fit */
    top = collective + scale * top, bottom = collective + scale * bottom;
    double shift = top > hi ? hi - top : bottom < lo ? lo - bottom : 0.0; /* 2. thrust moves */
    double mixed[4];
    for (int i = 0; i < 4; i++)
        mixed[i] = collective + shift + scale * roll_pitch[i];
    double share = 1.0; /* 3. the largest yaw share that fits every rotor */
    for (int i = 0; i < 4; i++) {
        double m = mixed[i], y = yaw[i];
        double room = y > 0.0 ? hi - m : lo - m;
        double limit = y != 0.0 ? room / y : 1.0;
        if (limit < share) /* min(share, limit) */
            share = limit;
    }
    share = clip(share, 0.0, 1.0);
    for (int i = 0; i < 4; i++)
        out[i] = mixed[i] + share * yaw[i];
}

static PyObject *
float_tuple(const double *v)
{
    PyObject *t = PyTuple_New(4);
    if (t == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < 4; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

/* mix(thrust_n, torque_nm, constants) -> RotorCommand or None: Mixer.mix, Eq. 7 then the rotor range. */
static PyObject *
cm_mix(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "mix() takes 3 arguments");
        return NULL;
    }
    if (rotor_command_type == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "fcu.core._cmixer.configure() was not called");
        return NULL;
    }
    PyObject *torque = args[1], *constants = args[2];
    if (!PyBytes_Check(constants) || PyBytes_GET_SIZE(constants) != K_COUNT * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_TypeError, "mix(): constants must be the packed mixer constants");
        return NULL;
    }
    double c[K_COUNT];
    memcpy(c, PyBytes_AS_STRING(constants), sizeof c);
    double u1, tx, ty, tz;
    if (!as_double(args[0], &u1) || !PyTuple_Check(torque) || PyTuple_GET_SIZE(torque) != 3
        || !as_double(PyTuple_GET_ITEM(torque, 0), &tx) || !as_double(PyTuple_GET_ITEM(torque, 1), &ty)
        || !as_double(PyTuple_GET_ITEM(torque, 2), &tz))
        Py_RETURN_NONE;
    double lo = c[K_SQ_MIN], hi = c[K_SQ_MAX];
    const double *m = c + K_INVERSE;
    /* Eq. 7 inverted: Omega_i^2 = a_i u1 + b_i tx + c_i ty + d_i tz */
    double s[4], requested[4], k[4];
    for (int i = 0; i < 4; i++)
        s[i] = m[4 * i] * u1 + m[4 * i + 1] * tx + m[4 * i + 2] * ty + m[4 * i + 3] * tz;
    for (int i = 0; i < 4; i++)
        requested[i] = signed_sqrt(s[i]); /* the speed Eq. 7 asks for: negative where it asks for negative thrust */
    for (int i = 0; i < 4; i++)
        k[i] = clip(s[i], lo, hi);
    int saturated = (s[0] != k[0] || s[1] != k[1]) || (s[2] != k[2] || s[3] != k[3]);
    if (c[K_DESATURATE] != 0.0 && saturated) {
        double roll_pitch[4], yaw[4], d[4];
        for (int i = 0; i < 4; i++) {
            roll_pitch[i] = m[4 * i + 1] * tx + m[4 * i + 2] * ty;
            yaw[i] = m[4 * i + 3] * tz;
        }
        desaturate(m[0] * u1, roll_pitch, yaw, lo, hi, d);
        for (int i = 0; i < 4; i++)
            k[i] = clip(d[i], lo, hi);
    }
    double speed[4];
    for (int i = 0; i < 4; i++) {
        if (!(k[i] >= 0.0) || !isfinite(k[i]) || !isfinite(requested[i]))
            Py_RETURN_NONE; /* math.sqrt would raise, or not a finite command: the Python's */
        speed[i] = sqrt(k[i]);
    }
    PyObject *items[3] = {float_tuple(speed), float_tuple(requested), Py_NewRef(saturated ? Py_True : Py_False)};
    if (items[0] == NULL || items[1] == NULL) {
        for (int i = 0; i < 3; i++)
            Py_XDECREF(items[i]);
        return NULL;
    }
    PyObject *o = rotor_command_type->tp_alloc(rotor_command_type, 3); /* as tuple.__new__(RotorCommand, ...) */
    if (o == NULL) {
        for (int i = 0; i < 3; i++)
            Py_DECREF(items[i]);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < 3; i++)
        PyTuple_SET_ITEM(o, i, items[i]);
    return o;
}

/* configure(RotorCommand): the class mix() returns. */
static PyObject *
cm_configure(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 1 || !PyType_Check(args[0]) || !PyType_IsSubtype((PyTypeObject *)args[0], &PyTuple_Type)
        || ((PyTypeObject *)args[0])->tp_basicsize != PyTuple_Type.tp_basicsize
        || ((PyTypeObject *)args[0])->tp_itemsize != PyTuple_Type.tp_itemsize) {
        PyErr_SetString(PyExc_TypeError, "configure() takes one NamedTuple class (a tuple subclass without slots)");
        return NULL;
    }
    Py_INCREF(args[0]);
    Py_XSETREF(rotor_command_type, (PyTypeObject *)args[0]);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"mix", (PyCFunction)(void (*)(void))cm_mix, METH_FASTCALL,
     "mix(thrust_n, torque_nm, constants) -> RotorCommand or None\n\n"
     "Mixer.mix for one vehicle, bit for bit; None where the Python reference must run."},
    {"configure", (PyCFunction)(void (*)(void))cm_configure, METH_FASTCALL,
     "configure(RotorCommand): the class of mix()'s result."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "fcu.core._cmixer",
    "The mixer (fcu.core.mixer.Mixer.mix: Eq. 7 and the desaturation) compiled, bit for bit with the Python.",
    -1, methods,
};

PyMODINIT_FUNC
PyInit__cmixer(void)
{
    PyObject *m = PyModule_Create(&module_def);
    if (m == NULL)
        return NULL;
    if (PyModule_AddIntConstant(m, "CONSTANTS", K_COUNT) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
