/* The local link's shared-memory rings (bus/local_link.py): one writer, one reader, in a memfd both processes map.

A ring is a header and SLOTS slots, in the buffer at a byte offset:

    offset   0  uint64 head      messages posted (the writer's; its own cache line)
    offset  64  uint64 tail      messages taken (the reader's)
    offset 128  uint32 sleeping  1 while the reader blocks on the socket (it wants a doorbell there)
    offset 192  SLOTS slots of SLOT_BYTES: uint32 length, then the message

The writer copies a message into slot head % SLOTS, then publishes head + 1; the reader copies slot tail % SLOTS,
then publishes tail + 1 (release / acquire: a slot is read only after it is written, and written again only after
it is read). A reader that is about to block sets `sleeping`, then looks at head once more; a writer publishes head,
then looks at `sleeping`. Both pairs are sequentially consistent, so at least one of the two sees the other: a
message posted while its reader falls asleep is either found by the reader or rung for (post returns 1: the caller
sends a doorbell on the socket). A spurious doorbell costs a wake-up, never a message.

Every call is made with the GIL held except spin's wait, so the Python threads of one process never post or take
at once (the autopilot's busy signal posts from a thread of its own). The values read from the buffer are the
other process's: a length or a count out of range raises ValueError (the caller drops the link), never reads
outside the buffer. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#define HEAD_OFFSET 0
#define TAIL_OFFSET 64
#define SLEEPING_OFFSET 128
#define SLOTS_OFFSET 192
#define SLOTS 8
#define MESSAGE_MAX 4096
#define SLOT_BYTES (8 + MESSAGE_MAX)
#define RING_BYTES (SLOTS_OFFSET + SLOTS * SLOT_BYTES)

typedef struct {
    Py_buffer view;
    uint8_t *ring;
} Ring;

static int ring_get(PyObject *buffer, Py_ssize_t offset, Ring *r) {
    if (PyObject_GetBuffer(buffer, &r->view, PyBUF_WRITABLE) < 0)
        return -1;
    if (offset < 0 || offset % 64 != 0 || r->view.len < offset + RING_BYTES) {
        PyBuffer_Release(&r->view);
        PyErr_SetString(PyExc_ValueError, "no ring at that offset of the buffer");
        return -1;
    }
    r->ring = (uint8_t *)r->view.buf + offset;
    return 0;
}

#define HEAD(r) ((uint64_t *)((r) + HEAD_OFFSET))
#define TAIL(r) ((uint64_t *)((r) + TAIL_OFFSET))
#define SLEEPING(r) ((uint32_t *)((r) + SLEEPING_OFFSET))
#define SLOT(r, n) ((r) + SLOTS_OFFSET + ((n) % SLOTS) * SLOT_BYTES)

static inline void cpu_relax(void) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__)
    __asm__ __volatile__("yield");
#endif
}

/* The next message as bytes, Py_None if there is none (a new reference), NULL with ValueError if the ring is
   corrupt. Called with the GIL held. */
static PyObject *take_one(uint8_t *ring) {
    uint64_t tail = __atomic_load_n(TAIL(ring), __ATOMIC_RELAXED);  /* ours: nobody else writes it */
    uint64_t head = __atomic_load_n(HEAD(ring), __ATOMIC_ACQUIRE);
    if (head == tail)
        Py_RETURN_NONE;
    if (head - tail > SLOTS) {
        PyErr_Format(PyExc_ValueError, "corrupt ring: %llu messages waiting in %d slots",
                     (unsigned long long)(head - tail), SLOTS);
        return NULL;
    }
    const uint8_t *slot = SLOT(ring, tail);
    uint32_t length;
    memcpy(&length, slot, sizeof length);
    if (length > MESSAGE_MAX) {
        PyErr_Format(PyExc_ValueError, "corrupt ring: a message of %u bytes (at most %d)", length, MESSAGE_MAX);
        return NULL;
    }
    PyObject *message = PyBytes_FromStringAndSize((const char *)slot + 8, length);
    if (message == NULL)
        return NULL;
    __atomic_store_n(TAIL(ring), tail + 1, __ATOMIC_RELEASE);
    return message;
}

static PyObject *cring_post(PyObject *self, PyObject *args) {
    PyObject *buffer;
    Py_ssize_t offset;
    Py_buffer message;
    Ring r;
    if (!PyArg_ParseTuple(args, "Ony*", &buffer, &offset, &message))
        return NULL;
    if (message.len > MESSAGE_MAX) {
        PyBuffer_Release(&message);
        return PyErr_Format(PyExc_ValueError, "a message of %zd bytes (at most %d)", message.len, MESSAGE_MAX);
    }
    if (ring_get(buffer, offset, &r) < 0) {
        PyBuffer_Release(&message);
        return NULL;
    }
    long result;
    uint64_t head = __atomic_load_n(HEAD(r.ring), __ATOMIC_RELAXED);  /* ours */
    uint64_t tail = __atomic_load_n(TAIL(r.ring), __ATOMIC_ACQUIRE);
    if (head - tail >= SLOTS) {
        result = -1;  /* full: the reader does not read */
    } else {
        uint8_t *slot = SLOT(r.ring, head);
        uint32_t length = (uint32_t)message.len;
        memcpy(slot, &length, sizeof length);
        memcpy(slot + 8, message.buf, (size_t)message.len);
        __atomic_store_n(HEAD(r.ring), head + 1, __ATOMIC_SEQ_CST);
        result = __atomic_load_n(SLEEPING(r.ring), __ATOMIC_SEQ_CST) ? 1 : 0;
    }
    PyBuffer_Release(&r.view);
    PyBuffer_Release(&message);
    return PyLong_FromLong(result);
}

static PyObject *cring_take(PyObject *self, PyObject *args) {
    PyObject *buffer;
    Py_ssize_t offset;
    Ring r;
    if (!PyArg_ParseTuple(args, "On", &buffer, &offset) || ring_get(buffer, offset, &r) < 0)
        return NULL;
    PyObject *message = take_one(r.ring);
    PyBuffer_Release(&r.view);
    return message;
}

static double monotonic_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static PyObject *cring_spin(PyObject *self, PyObject *args) {
    PyObject *buffer, *flags;
    Py_ssize_t offset;
    double seconds;
    Ring r;
    Py_buffer stop;
    if (!PyArg_ParseTuple(args, "OnOd", &buffer, &offset, &flags, &seconds))
        return NULL;
    if (PyObject_GetBuffer(flags, &stop, PyBUF_SIMPLE) < 0)
        return NULL;
    if (stop.len < 1) {
        PyBuffer_Release(&stop);
        PyErr_SetString(PyExc_ValueError, "the stop flags are empty");
        return NULL;
    }
    if (ring_get(buffer, offset, &r) < 0) {
        PyBuffer_Release(&stop);
        return NULL;
    }
    const volatile uint8_t *stopped = (const volatile uint8_t *)stop.buf;
    int found = 0;
    Py_BEGIN_ALLOW_THREADS
    double end = monotonic_s() + seconds;
    for (unsigned n = 1;; n++) {
        if (__atomic_load_n(HEAD(r.ring), __ATOMIC_ACQUIRE) != __atomic_load_n(TAIL(r.ring), __ATOMIC_RELAXED)) {
            found = 1;
            break;
        }
        if (*stopped)
            break;
        if (n % 32 == 0 && monotonic_s() >= end)
            break;
        cpu_relax();
    }
    Py_END_ALLOW_THREADS
    PyObject *message = found ? take_one(r.ring) : (Py_INCREF(Py_None), Py_None);
    PyBuffer_Release(&r.view);
    PyBuffer_Release(&stop);
    return message;
}

static PyObject *cring_sleep(PyObject *self, PyObject *args) {
    PyObject *buffer;
    Py_ssize_t offset;
    Ring r;
    if (!PyArg_ParseTuple(args, "On", &buffer, &offset) || ring_get(buffer, offset, &r) < 0)
        return NULL;
    __atomic_store_n(SLEEPING(r.ring), 1, __ATOMIC_SEQ_CST);
    PyObject *message = take_one(r.ring);  /* head looked at after `sleeping` is set (see the file's comment) */
    if (message != Py_None)
        __atomic_store_n(SLEEPING(r.ring), 0, __ATOMIC_RELAXED);
    PyBuffer_Release(&r.view);
    return message;
}

static PyObject *cring_awake(PyObject *self, PyObject *args) {
    PyObject *buffer;
    Py_ssize_t offset;
    Ring r;
    if (!PyArg_ParseTuple(args, "On", &buffer, &offset) || ring_get(buffer, offset, &r) < 0)
        return NULL;
    __atomic_store_n(SLEEPING(r.ring), 0, __ATOMIC_RELAXED);
    PyBuffer_Release(&r.view);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"post", cring_post, METH_VARARGS,
     "post(buffer, offset, message) -> 0 posted, 1 posted and the reader sleeps (ring its doorbell), -1 full"},
    {"take", cring_take, METH_VARARGS, "take(buffer, offset) -> the next message, or None"},
    {"spin", cring_spin, METH_VARARGS,
     "spin(buffer, offset, stop_flags, seconds) -> the next message, or None after `seconds` or once stop_flags[0]"
     " is set (the wait runs without the GIL)"},
    {"sleep", cring_sleep, METH_VARARGS,
     "sleep(buffer, offset) -> mark the reader asleep; a message that came meanwhile (then awake again), or None"},
    {"awake", cring_awake, METH_VARARGS, "awake(buffer, offset): the reader no longer sleeps"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_cring", "The local link's shared-memory rings.", -1,
                                    methods};

PyMODINIT_FUNC PyInit__cring(void) {
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    if (PyModule_AddIntConstant(m, "RING_BYTES", RING_BYTES) < 0 || PyModule_AddIntConstant(m, "SLOTS", SLOTS) < 0
        || PyModule_AddIntConstant(m, "MESSAGE_MAX", MESSAGE_MAX) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
