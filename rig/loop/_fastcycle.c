/* The loop's steady-state cycle in C: rig.loop.fastcycle is its only user.
 *
 * The Python cycle (rig/loop/cycle.py, ControlLoop._cycle_all) is the
 * reference: this runs the same cycle, bit for bit, only while nothing but
 * the usual happens (valid datagrams with the next counters and status 0, one
 * per read or a backlog of them; acknowledgements and bookkeeping TPDO1s on the
 * CAN side) and returns to the
 * Python cycle for everything else, before consuming it. Every state it
 * changes lives in the double arrays the Python side hands it (their layout
 * is the *_STATE tuples below, which the owners' export/restore methods
 * fill and read), so the Python side continues exactly where this stopped.
 *
 * Built with -O2 -ffp-contract=off -fno-fast-math: every product and every
 * sum is rounded once, in the order the Python code writes it.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <errno.h>
#include <math.h>
#include <poll.h>
#include <stdint.h>
#include <string.h>
#include <sys/select.h>
#include <time.h>
#include <unistd.h>

/* ---- state layouts (exported as tuples of names; the owners' fields) ---- */
enum { L_K, L_N_GYRO, L_SAT_SINCE, L_U_AZ, L_U_EL, L_T_PREV, L_DUE, L_TIMEOUT, L_SQ_AZ, L_SQ_EL,
       L_SATURATED, L_DRIVE_LIMITED, L_LAST_LATENCY, L_DRIVE_LIMITED_AZ, L_DRIVE_LIMITED_EL, L_NOW, L_SIZE };
static const char *loop_fields[] = {"k", "n_gyro", "sat_since", "u_az", "u_el", "t_prev", "due", "timeout",
                                    "sq_az", "sq_el", "saturated_samples", "drive_limited_samples",
                                    "last_latency_s", "drive_limited_samples_az", "drive_limited_samples_el",
                                    "now", NULL};
enum { G_LAST_COUNTER, G_SAMPLES, G_BYTES, G_DATAGRAM_BYTES, G_WAITED, G_SIZE };
static const char *gyro_fields[] = {"last_counter", "samples", "bytes_received", "datagram_bytes", "waited", NULL};
enum { P_COUNTDOWN, P_HEARTBEATS, P_HB_ON, P_CLAMPED_AZ, P_CLAMPED_EL, P_HANGUPS, P_EMPTY_READS, P_RX_CLEAN,
       P_SIZE };
static const char *pair_fields[] = {"hb_countdown", "cyclic_heartbeats", "heartbeat_on", "clamped_az",
                                    "clamped_el", "hangups", "empty_reads", "rx_clean", NULL};
#define RING 32
enum { D_USABLE, D_TPDO_IN_PYTHON, D_SYNCS, D_DUE, D_STATUSWORD, D_TORQUE, D_CURRENT, D_TPDOS, D_LIMIT,
       D_LIMIT_TPDOS, D_SINCE_ENABLE, D_PACKED, D_RING, D_SIZE = D_RING + RING };
static const char *drive_fields[] = {"usable", "tpdo_in_python", "syncs_since_tpdo", "tpdo_due_s",
                                     "statusword", "torque_actual", "current_actual", "tpdo_count",
                                     "internal_limit", "internal_limit_tpdos", "tpdos_since_enable",
                                     "cycles_packed", NULL}; /* then the ring of RING targets */
/* controller: x[n], then these */
enum { C_CX, C_UL = 2, C_UA = 4, C_LO = 6, C_HI = 8, C_SAT = 10, C_LIMITED = 12, C_E = 13, C_PENDING = 15,
       C_SIZE = 16 };
static const char *ctrl_fields[] = {"cx0", "cx1", "ul0", "ul1", "ua0", "ua1", "lo0", "lo1", "hi0", "hi1",
                                    "sat0", "sat1", "limited", "e0", "e1", "pending", NULL};

/* what run() returns: where the Python cycle takes over */
enum {
    R_BOUNDARY,  /* at a sample boundary, nothing read: the Python iteration runs next */
    R_AGAIN,     /* at a boundary, the cycle bound reached: call run() again */
    R_GYRO,      /* bytes read and not handled: fed to the gyro's parser, then the Python iteration */
    R_TIMEOUT,   /* no datagram within the timeout: the gyro's timeout error */
    R_SEND,      /* a NaN current: the pair's send_currents raises for it */
    R_SATURATED, /* the saturation watchdog tripped */
    R_RECEIVE,   /* the cycle done but its reception: the pair's receive() (bytes handed back) */
    R_WATCH,     /* the cycle done but the TPDO1 watchdog, which trips: the pair's watch(now) */
};

#define FD_READ_BYTES 4096
#define DATAGRAM 18
#define BACKLOG_MAX (FD_READ_BYTES / DATAGRAM) /* datagrams one read can bring */
#define RATE_ID 0x90
#define ROW_WIDTH 21
/* a trace record, CanTrace's RECORD: time (double), identifier (u32), flags, length, 2 pad, 8 data,
 * little-endian (the host's order: the glue uses the ring only on a little-endian host) */
#define TRACE_RECORD_FORMAT "<dIBB2x8s"
#define TRACE_RECORD_BYTES 24
#define TRACE_FRAMES 8 /* frames of one cycle at most: 2 RPDOs, the SYNC, the heartbeat, guarding */
#define RX_BYTES 65536 /* one read of the SLCAN line, as take_frame_lines reads it */
/* drivers/cia402/slcan.py: _EMPTY_READS_BEFORE_LOOK */
#define EMPTY_READS_BEFORE_LOOK 4

typedef struct {
    double *d;
    Py_buffer view;
    int held;
} dbuf;

typedef struct {
    dbuf st, blocked; /* the state; [1.0] while the drive's check() raises */
    unsigned char *rpdo; /* the drive's RPDO1 data (4 bytes) */
    PyObject *rpdo_obj;
    long cob_id;
    int n_bytes, torque_at, current_at, every;
    double gain, limit, timeout_s;
} drive_t;

typedef struct {
    PyObject_HEAD
    /* the loop */
    dbuf loop, control, sum_sq, last_rate, latencies, ctrl;
    double T, spin_s, gyro_timeout_s;
    long long max_sat, max_cycles;
    int use_wait;
    PyObject *stats, *inj_az, *inj_el;
    /* the gyro */
    dbuf gyro;
    int gyro_fd, az_ch, el_ch;
    double az_scale, el_scale;
    double stale_after_s;
    /* one read of the gyro; a backlog (several datagrams read at once) is
     * acted on datagram by datagram, each with its estimated arrival */
    unsigned char chunk[FD_READ_BYTES];
    int pend_at, pend_n;  /* the next datagram of the backlog, how many are left */
    double pend_t_read;   /* when the backlog was read */
    double pend_ts[BACKLOG_MAX];
    PyObject *rest;       /* what was left of a backlog when run() returned (bytes), or NULL */
    double rest_t_read;
    /* the controller */
    int n;
    double *M, *H; /* (n+2) x (n+2) row-major [[A, B], [C, D]]; n x 2 */
    double lim[2], step[2];
    /* the pair */
    dbuf pair;
    drive_t drv[2];
    int can_fd;
    PyObject *text_obj;
    Py_ssize_t slot[2], n_plain, n_all;
    long long hb_every;
    PyObject *subscribers, *lock, *unread, *write_rest;
    /* the CAN trace's ring (an untraced run: trace_on 0), recorded as the traced link does */
    int trace_on;
    Py_buffer trace_ring, trace_pos; /* TRACE_RECORD_BYTES records; int64 recorded, written, dropped */
    int ring_held, pos_held;
    long long trace_cap;
    int trace_n_plain, trace_n_all, trace_rx_flags;
    uint32_t trace_id[TRACE_FRAMES];
    unsigned char trace_flags[TRACE_FRAMES];
    PyObject *trace_data[TRACE_FRAMES]; /* bytes or bytearray, re-read each cycle */
    PyObject *live, *live_countdown, *live_heartbeats; /* the pair's attributes its watch thread reads */
    unsigned char *rx; /* the reception's buffer (RX_BYTES) */
    /* the recorder (None: none) */
    PyObject *rec_room, *rec_written;
    Py_buffer block;
    int block_held;
    Py_ssize_t rec_at, rec_room_rows, rec_rows;
} Cycle;

static PyObject *s_active, *s_acquire, *s_release, *s_samples;

static const char HEX[] = "0123456789ABCDEF";

static double monotonic_s(void);

/* ---- the CAN trace: one record as CanTrace.record packs it (TRACE_RECORD_FORMAT) ---- */
static void trace_frame(Cycle *self, double t, uint32_t can_id, int flags, const unsigned char *data, Py_ssize_t len) {
    int64_t *pos = (int64_t *)self->trace_pos.buf;
    int64_t head = pos[0];
    if (head - pos[1] >= self->trace_cap) {
        pos[2] += 1; /* the ring is full: counted, as record() does */
        return;
    }
    unsigned char *r = (unsigned char *)self->trace_ring.buf + (head % self->trace_cap) * TRACE_RECORD_BYTES;
    memcpy(r, &t, 8);
    memcpy(r + 8, &can_id, 4);
    r[12] = (unsigned char)flags;
    r[13] = (unsigned char)len;
    memset(r + 14, 0, 10);
    memcpy(r + 16, data, (size_t)(len < 8 ? len : 8));
    pos[0] = head + 1; /* after the record: the writer thread reads up to here */
}

/* the cycle's frames, as sent just now (TracedLink.record_sent) */
static void trace_sent(Cycle *self, int heartbeat) {
    double t = monotonic_s();
    int n = heartbeat ? self->trace_n_all : self->trace_n_plain;
    for (int i = 0; i < n; i++) {
        PyObject *d = self->trace_data[i];
        const unsigned char *data;
        Py_ssize_t len;
        if (PyByteArray_Check(d)) {
            data = (const unsigned char *)PyByteArray_AS_STRING(d);
            len = PyByteArray_GET_SIZE(d);
        } else {
            data = (const unsigned char *)PyBytes_AS_STRING(d);
            len = PyBytes_GET_SIZE(d);
        }
        trace_frame(self, t, self->trace_id[i], self->trace_flags[i], data, len);
    }
}
static uint32_t crc_table[256];

static void make_crc_table(void) {
    for (uint32_t b = 0; b < 256; b++) {
        uint32_t r = b << 24;
        for (int i = 0; i < 8; i++) r = (r & 0x80000000u) ? (r << 1) ^ 0x04C11DB7u : (r << 1);
        crc_table[b] = r;
    }
}

/* CRC-32/MPEG-2 of the 14 bytes before a 0x90 datagram's CRC and its two zero pad bytes */
static int crc_ok(const unsigned char *p) {
    uint32_t r = 0xFFFFFFFFu;
    for (int i = 0; i < 14; i++) r = (r << 8) ^ crc_table[(r >> 24) ^ p[i]];
    for (int i = 0; i < 2; i++) r = (r << 8) ^ crc_table[(r >> 24)];
    uint32_t got = ((uint32_t)p[14] << 24) | ((uint32_t)p[15] << 16) | ((uint32_t)p[16] << 8) | p[17];
    return r == got;
}

static double monotonic_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)((long long)ts.tv_sec * 1000000000LL + ts.tv_nsec) / 1e9;
}

static int get_dbuf(PyObject *params, const char *key, dbuf *b, Py_ssize_t min_len) {
    PyObject *o = PyDict_GetItemString(params, key);
    if (o == NULL) {
        PyErr_Format(PyExc_KeyError, "fast cycle: parameter %s missing", key);
        return -1;
    }
    if (PyObject_GetBuffer(o, &b->view, PyBUF_WRITABLE | PyBUF_FORMAT) < 0) return -1;
    b->held = 1;
    if (b->view.format == NULL || strcmp(b->view.format, "d") != 0 || b->view.len < min_len * 8) {
        PyErr_Format(PyExc_ValueError, "fast cycle: %s must be a writable double buffer of %zd", key, min_len);
        return -1;
    }
    b->d = (double *)b->view.buf;
    return 0;
}

static void release_dbuf(dbuf *b) {
    if (b->held) PyBuffer_Release(&b->view);
    b->held = 0;
}

static int get_double(PyObject *params, const char *key, double *out) {
    PyObject *o = PyDict_GetItemString(params, key);
    if (o == NULL) {
        PyErr_Format(PyExc_KeyError, "fast cycle: parameter %s missing", key);
        return -1;
    }
    *out = PyFloat_AsDouble(o);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int get_ll(PyObject *params, const char *key, long long *out) {
    PyObject *o = PyDict_GetItemString(params, key);
    if (o == NULL) {
        PyErr_Format(PyExc_KeyError, "fast cycle: parameter %s missing", key);
        return -1;
    }
    *out = PyLong_AsLongLong(o);
    return (*out == -1 && PyErr_Occurred()) ? -1 : 0;
}

static PyObject *get_obj(PyObject *params, const char *key) {
    PyObject *o = PyDict_GetItemString(params, key);
    if (o == NULL) PyErr_Format(PyExc_KeyError, "fast cycle: parameter %s missing", key);
    else Py_INCREF(o);
    return o;
}

static double *get_doubles(PyObject *params, const char *key, Py_ssize_t n) {
    PyObject *o = PyDict_GetItemString(params, key);
    if (o == NULL) {
        PyErr_Format(PyExc_KeyError, "fast cycle: parameter %s missing", key);
        return NULL;
    }
    PyObject *seq = PySequence_Fast(o, "a sequence of floats expected");
    if (seq == NULL) return NULL;
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "fast cycle: %s has %zd values, %zd expected", key,
                     PySequence_Fast_GET_SIZE(seq), n);
        return NULL;
    }
    double *out = PyMem_Malloc(sizeof(double) * (n ? n : 1));
    if (out == NULL) {
        Py_DECREF(seq);
        PyErr_NoMemory();
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (out[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            PyMem_Free(out);
            return NULL;
        }
    }
    Py_DECREF(seq);
    return out;
}

static void Cycle_dealloc(Cycle *self) {
    dbuf *bufs[] = {&self->loop, &self->control, &self->sum_sq, &self->last_rate, &self->latencies,
                    &self->ctrl, &self->gyro, &self->pair, &self->drv[0].st, &self->drv[1].st,
                    &self->drv[0].blocked, &self->drv[1].blocked};
    for (size_t i = 0; i < sizeof bufs / sizeof bufs[0]; i++) release_dbuf(bufs[i]);
    if (self->block_held) PyBuffer_Release(&self->block);
    PyMem_Free(self->M);
    PyMem_Free(self->H);
    PyMem_Free(self->rx);
    Py_XDECREF(self->stats);
    Py_XDECREF(self->rest);
    Py_XDECREF(self->inj_az);
    Py_XDECREF(self->inj_el);
    Py_XDECREF(self->text_obj);
    Py_XDECREF(self->drv[0].rpdo_obj);
    Py_XDECREF(self->drv[1].rpdo_obj);
    Py_XDECREF(self->subscribers);
    Py_XDECREF(self->lock);
    Py_XDECREF(self->unread);
    Py_XDECREF(self->write_rest);
    if (self->ring_held) PyBuffer_Release(&self->trace_ring);
    if (self->pos_held) PyBuffer_Release(&self->trace_pos);
    for (int i = 0; i < TRACE_FRAMES; i++) Py_XDECREF(self->trace_data[i]);
    Py_XDECREF(self->live);
    Py_XDECREF(self->live_countdown);
    Py_XDECREF(self->live_heartbeats);
    Py_XDECREF(self->rec_room);
    Py_XDECREF(self->rec_written);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int drive_init(PyObject *params, const char *which, drive_t *d) {
    char key[64];
    long long v;
#define KEY(name) (snprintf(key, sizeof key, "%s_%s", which, name), key)
    if (get_dbuf(params, KEY("state"), &d->st, D_SIZE) < 0) return -1;
    if (get_dbuf(params, KEY("blocked"), &d->blocked, 1) < 0) return -1;
    d->rpdo_obj = get_obj(params, KEY("rpdo"));
    if (d->rpdo_obj == NULL) return -1;
    if (!PyByteArray_Check(d->rpdo_obj) || PyByteArray_GET_SIZE(d->rpdo_obj) != 4) {
        PyErr_SetString(PyExc_ValueError, "fast cycle: an RPDO's data must be a bytearray of 4");
        return -1;
    }
    d->rpdo = (unsigned char *)PyByteArray_AS_STRING(d->rpdo_obj);
    if (get_ll(params, KEY("cob_id"), &v) < 0) return -1;
    d->cob_id = (long)v;
    if (get_ll(params, KEY("tpdo_bytes"), &v) < 0) return -1;
    d->n_bytes = (int)v;
    if (get_ll(params, KEY("torque_at"), &v) < 0) return -1;
    d->torque_at = (int)v;
    if (get_ll(params, KEY("current_at"), &v) < 0) return -1;
    d->current_at = (int)v;
    if (get_ll(params, KEY("every_n_sync"), &v) < 0) return -1;
    d->every = (int)v;
    if (get_double(params, KEY("gain"), &d->gain) < 0) return -1;
    if (get_double(params, KEY("limit"), &d->limit) < 0) return -1;
    if (get_double(params, KEY("tpdo_timeout_s"), &d->timeout_s) < 0) return -1;
#undef KEY
    return 0;
}

/* the trace's ring and the frames recorded (a None "trace_frames": an untraced run) */
static int trace_init(Cycle *self, PyObject *params) {
    PyObject *frames = PyDict_GetItemString(params, "trace_frames");
    if (frames == NULL) {
        PyErr_SetString(PyExc_KeyError, "fast cycle: parameter trace_frames missing");
        return -1;
    }
    if (frames == Py_None) return 0;
    PyObject *ring = PyDict_GetItemString(params, "trace_ring"), *pos = PyDict_GetItemString(params, "trace_positions");
    long long cap, n_plain, rx_flags;
    if (ring == NULL || pos == NULL) {
        PyErr_SetString(PyExc_KeyError, "fast cycle: parameter trace_ring or trace_positions missing");
        return -1;
    }
    if (get_ll(params, "trace_capacity", &cap) < 0 || get_ll(params, "trace_n_plain", &n_plain) < 0 ||
        get_ll(params, "trace_rx_flags", &rx_flags) < 0)
        return -1;
    if (PyObject_GetBuffer(ring, &self->trace_ring, PyBUF_WRITABLE) < 0) return -1;
    self->ring_held = 1;
    if (PyObject_GetBuffer(pos, &self->trace_pos, PyBUF_WRITABLE | PyBUF_FORMAT) < 0) return -1;
    self->pos_held = 1;
    if (self->trace_pos.format == NULL || strcmp(self->trace_pos.format, "q") != 0 || self->trace_pos.len != 3 * 8 ||
        cap < 1 || self->trace_ring.len != cap * TRACE_RECORD_BYTES) {
        PyErr_SetString(PyExc_ValueError, "fast cycle: the trace's ring or positions do not fit its capacity");
        return -1;
    }
    self->trace_cap = cap;
    PyObject *seq = PySequence_Fast(frames, "fast cycle: trace_frames must be a sequence");
    if (seq == NULL) return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n > TRACE_FRAMES || n_plain < 0 || n_plain > n) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "fast cycle: too many traced frames");
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        unsigned long can_id;
        int flags;
        PyObject *data;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, i), "kiO", &can_id, &flags, &data)) {
            Py_DECREF(seq);
            return -1;
        }
        Py_ssize_t len = PyByteArray_Check(data) ? PyByteArray_GET_SIZE(data) : PyBytes_Check(data) ? PyBytes_GET_SIZE(data) : -1;
        if (len < 0 || len > 8) {
            Py_DECREF(seq);
            PyErr_SetString(PyExc_ValueError, "fast cycle: a traced frame's data is bytes or a bytearray of at most 8");
            return -1;
        }
        Py_INCREF(data);
        self->trace_data[i] = data;
        self->trace_id[i] = (uint32_t)can_id;
        self->trace_flags[i] = (unsigned char)flags;
    }
    Py_DECREF(seq);
    self->trace_n_all = (int)n;
    self->trace_n_plain = (int)n_plain;
    self->trace_rx_flags = (int)rx_flags;
    self->trace_on = 1;
    return 0;
}

static int Cycle_init(Cycle *self, PyObject *args, PyObject *kwds) {
    PyObject *params;
    long long v;
    if (!PyArg_ParseTuple(args, "O!", &PyDict_Type, &params)) return -1;
    if (get_ll(params, "n_states", &v) < 0) return -1;
    self->n = (int)v;
    int n = self->n;
    if (get_dbuf(params, "loop_state", &self->loop, L_SIZE) < 0) return -1;
    if (get_dbuf(params, "control", &self->control, 2) < 0) return -1;
    if (get_dbuf(params, "sum_sq", &self->sum_sq, 2) < 0) return -1;
    if (get_dbuf(params, "last_rate", &self->last_rate, 2) < 0) return -1;
    if (get_dbuf(params, "latencies", &self->latencies, 1) < 0) return -1;
    if (get_dbuf(params, "controller_state", &self->ctrl, n + C_SIZE) < 0) return -1;
    if (get_dbuf(params, "gyro_state", &self->gyro, G_SIZE) < 0) return -1;
    if (get_dbuf(params, "pair_state", &self->pair, P_SIZE) < 0) return -1;
    if (get_double(params, "sample_time_s", &self->T) < 0) return -1;
    if (get_double(params, "spin_s", &self->spin_s) < 0) return -1;
    if (get_double(params, "gyro_timeout_s", &self->gyro_timeout_s) < 0) return -1;
    if (get_double(params, "stale_after_s", &self->stale_after_s) < 0) return -1;
    if (get_ll(params, "max_saturation_samples", &self->max_sat) < 0) return -1;
    if (get_ll(params, "max_cycles", &self->max_cycles) < 0) return -1;
    if (get_ll(params, "use_wait", &v) < 0) return -1;
    self->use_wait = (int)v;
    if ((self->stats = get_obj(params, "stats")) == NULL) return -1;
    if ((self->inj_az = get_obj(params, "injection_az")) == NULL) return -1;
    if ((self->inj_el = get_obj(params, "injection_el")) == NULL) return -1;
    if (get_ll(params, "gyro_fd", &v) < 0) return -1;
    self->gyro_fd = (int)v;
    if (get_ll(params, "az_channel", &v) < 0) return -1;
    self->az_ch = (int)v;
    if (get_ll(params, "el_channel", &v) < 0) return -1;
    self->el_ch = (int)v;
    if (self->az_ch < 0 || self->az_ch > 2 || self->el_ch < 0 || self->el_ch > 2) {
        PyErr_SetString(PyExc_ValueError, "fast cycle: a gyro channel is 0, 1 or 2");
        return -1;
    }
    if (get_double(params, "az_scale", &self->az_scale) < 0) return -1;
    if (get_double(params, "el_scale", &self->el_scale) < 0) return -1;
    if ((self->M = get_doubles(params, "M", (Py_ssize_t)(n + 2) * (n + 2))) == NULL) return -1;
    if ((self->H = get_doubles(params, "H", (Py_ssize_t)n * 2)) == NULL) return -1;
    double *tmp = get_doubles(params, "limit_A", 2);
    if (tmp == NULL) return -1;
    memcpy(self->lim, tmp, sizeof self->lim);
    PyMem_Free(tmp);
    if ((tmp = get_doubles(params, "max_step_A", 2)) == NULL) return -1;
    memcpy(self->step, tmp, sizeof self->step);
    PyMem_Free(tmp);
    if (drive_init(params, "az", &self->drv[0]) < 0 || drive_init(params, "el", &self->drv[1]) < 0) return -1;
    if (get_ll(params, "can_fd", &v) < 0) return -1;
    self->can_fd = (int)v;
    if ((self->text_obj = get_obj(params, "text")) == NULL) return -1;
    if (!PyByteArray_Check(self->text_obj)) {
        PyErr_SetString(PyExc_ValueError, "fast cycle: the cyclic text must be a bytearray");
        return -1;
    }
    long long s0, s1, np_, na;
    if (get_ll(params, "slot_az", &s0) < 0 || get_ll(params, "slot_el", &s1) < 0 ||
        get_ll(params, "n_plain", &np_) < 0 || get_ll(params, "n_all", &na) < 0)
        return -1;
    Py_ssize_t len = PyByteArray_GET_SIZE(self->text_obj);
    if (s0 < 0 || s1 < 0 || s0 + 8 > np_ || s1 + 8 > np_ || np_ > na || na != len) {
        PyErr_SetString(PyExc_ValueError, "fast cycle: slots or lengths outside the cyclic text");
        return -1;
    }
    self->slot[0] = (Py_ssize_t)s0;
    self->slot[1] = (Py_ssize_t)s1;
    self->n_plain = (Py_ssize_t)np_;
    self->n_all = (Py_ssize_t)na;
    if (get_ll(params, "hb_every", &self->hb_every) < 0) return -1;
    if ((self->subscribers = get_obj(params, "subscribers")) == NULL) return -1;
    if ((self->lock = get_obj(params, "rx_lock")) == NULL) return -1;
    if ((self->unread = get_obj(params, "unread")) == NULL) return -1;
    if ((self->write_rest = get_obj(params, "write_rest")) == NULL) return -1;
    if (trace_init(self, params) < 0) return -1;
    PyObject *live = PyDict_GetItemString(params, "live");
    if (live != NULL && live != Py_None) {
        PyObject *owner, *a, *b;
        if (!PyArg_ParseTuple(live, "OUU", &owner, &a, &b)) return -1;
        Py_INCREF(owner);
        Py_INCREF(a);
        Py_INCREF(b);
        self->live = owner;
        self->live_countdown = a;
        self->live_heartbeats = b;
    }
    if ((self->rec_room = get_obj(params, "recorder_room")) == NULL) return -1;
    if ((self->rec_written = get_obj(params, "recorder_written")) == NULL) return -1;
    if ((self->rx = PyMem_Malloc(RX_BYTES)) == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

/* ---- the recorder's block ---- */
static int rec_fetch(Cycle *self) {
    PyObject *t = PyObject_CallNoArgs(self->rec_room);
    if (t == NULL) return -1;
    Py_ssize_t at, room;
    PyObject *blk;
    if (!PyArg_ParseTuple(t, "Onn", &blk, &at, &room)) {
        Py_DECREF(t);
        return -1;
    }
    if (PyObject_GetBuffer(blk, &self->block, PyBUF_WRITABLE) < 0) {
        Py_DECREF(t);
        return -1;
    }
    Py_DECREF(t);
    self->block_held = 1;
    if (at < 0 || room < 1 || (at + room * ROW_WIDTH) * 8 > self->block.len) {
        PyErr_SetString(PyExc_ValueError, "fast cycle: the recorder's room lies outside its block");
        return -1;
    }
    self->rec_at = at;
    self->rec_room_rows = room;
    self->rec_rows = 0;
    return 0;
}

/* the rows written since the last fetch, told to the recorder (which may hand its block over) */
static int rec_flush(Cycle *self) {
    if (!self->block_held) return 0;
    /* a pending Ctrl-C's handler runs here, not at the entry of the recorder's
     * bookkeeping below, where its KeyboardInterrupt would lose the rows told
     * of: the error path flushes them (the exception set aside) */
    if (PyErr_CheckSignals() < 0) return -1;
    PyBuffer_Release(&self->block);
    self->block_held = 0;
    if (self->rec_rows == 0) return 0;
    Py_ssize_t rows = self->rec_rows;
    self->rec_rows = 0;
    PyObject *r = PyObject_CallFunction(self->rec_written, "n", rows);
    if (r == NULL) return -1;
    Py_DECREF(r);
    return 0;
}

static int rec_row(Cycle *self, const double *row) {
    if (!self->block_held && rec_fetch(self) < 0) return -1;
    double *d = (double *)self->block.buf + self->rec_at + self->rec_rows * ROW_WIDTH;
    memcpy(d, row, sizeof(double) * ROW_WIDTH);
    self->rec_rows++;
    return 0;
}

/* ---- waits (the GIL released by the caller) ---- */
static int fd_ready(int fd) {
    struct pollfd p = {fd, POLLIN, 0};
    return poll(&p, 1, 0) > 0;
}

/* 1 when a signal interrupted the wait (its handler is to run: Ctrl-C, SIGTERM) */
static int select_for(int fd, double seconds) {
    /* poll, not select: an fd_set holds descriptors below FD_SETSIZE (1024) only */
    struct pollfd p = {fd, POLLIN, 0};
    struct timespec ts;
    double whole = floor(seconds);
    ts.tv_sec = (time_t)whole;
    ts.tv_nsec = (long)((seconds - whole) * 1e9);
    return ppoll(&p, 1, &ts, NULL) < 0 && errno == EINTR;
}

/* ---- one drive's TPDO1 line: 1 applied, 0 not for this path ---- */
static int hexval(int c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    return -1;
}

static int tpdo_line(drive_t *dv, const unsigned char *line, Py_ssize_t len) {
    double *s = dv->st.d;
    if (len < 5) return 0;
    int dlc = line[4] - '0';
    if (dlc < 0 || dlc > 8) return 0;
    Py_ssize_t digits = len - 5;
    if (digits != 2 * dlc && digits != 2 * dlc + 4) return 0;
    unsigned char data[8];
    for (int i = 0; i < dlc; i++) {
        int hi = hexval(line[5 + 2 * i]), lo = hexval(line[6 + 2 * i]);
        if (hi < 0 || lo < 0) return 0;
        data[i] = (unsigned char)(hi << 4 | lo);
    }
    for (Py_ssize_t i = 5 + 2 * dlc; i < len; i++)
        if (hexval(line[i]) < 0) return 0;
    if (dlc != dv->n_bytes || s[D_USABLE] == 0.0 || s[D_TPDO_IN_PYTHON] != 0.0) return 0;
    unsigned sw = data[0] | (unsigned)data[1] << 8;
    if ((sw & 0x6F) != 0x27 || (sw & 0x1200) != 0x1200) return 0;
    /* the drive's _on_tpdo, pure bookkeeping */
    s[D_STATUSWORD] = sw;
    if (dv->torque_at) s[D_TORQUE] = (int16_t)(data[2 * dv->torque_at] | data[2 * dv->torque_at + 1] << 8);
    if (dv->current_at) s[D_CURRENT] = (int16_t)(data[2 * dv->current_at] | data[2 * dv->current_at + 1] << 8);
    s[D_TPDOS] += 1.0;
    s[D_SYNCS] = 0.0;
    int limited = (sw & 0x0800) != 0;
    s[D_LIMIT] = limited;
    if (limited) s[D_LIMIT_TPDOS] += 1.0;
    s[D_SINCE_ENABLE] += 1.0;
    return 1;
}

/* The cycle's reception: 0 all taken, 1 hand back (bytes from `*rest` on, or none), -1 error. */
static int receive(Cycle *self, PyObject **rest) {
    double *P = self->pair.d;
    *rest = NULL;
    if (P[P_RX_CLEAN] == 0.0) return 1;
    PyObject *got = PyObject_CallMethodOneArg(self->lock, s_acquire, Py_False);
    if (got == NULL) return -1;
    int locked = got == Py_True;
    Py_DECREF(got);
    if (!locked) return 1; /* another reader (an SDO's notifier): the Python receive waits for it */
    unsigned char *buf = self->rx;
    ssize_t n = read(self->can_fd, buf, RX_BYTES);
    int err = errno;
    int result = 0;
    if (n < 0) {
        result = err == EAGAIN || err == EWOULDBLOCK ? 0 : 1; /* an error: the Python read raises it */
    } else if (n == 0) {
        /* a raw tty's "nothing" (VMIN 0), or a hang-up: as take_frame_lines tells them apart,
         * by a select once the line was empty a few times in a row; a hang-up goes to it */
        if (++P[P_EMPTY_READS] >= EMPTY_READS_BEFORE_LOOK && fd_ready(self->can_fd)) {
            P[P_EMPTY_READS] -= 1.0; /* its own read counts this one */
            result = 1;
        }
    } else {
        P[P_HANGUPS] = 0.0;
        P[P_EMPTY_READS] = 0.0;
        Py_ssize_t pos = 0;
        if (memchr(buf, '\a', (size_t)n) != NULL) {
            result = 1;
        }
        while (result == 0 && pos < n) {
            unsigned char *cr = memchr(buf + pos, '\r', (size_t)(n - pos));
            if (cr == NULL) {
                result = 1; /* a partial line */
                break;
            }
            const unsigned char *line = buf + pos;
            Py_ssize_t len = cr - line;
            if (len == 0 || line[0] != 't') {
                pos += len + 1; /* acknowledgements, and what the cycle never decodes */
                continue;
            }
            if (len < 4) {
                result = 1;
                break;
            }
            int a = hexval(line[1]), b = hexval(line[2]), c = hexval(line[3]);
            if (a < 0 || b < 0 || c < 0) {
                result = 1;
                break;
            }
            long id = a << 8 | b << 4 | c;
            PyObject *key = PyLong_FromLong(id);
            if (key == NULL) {
                result = -1;
                break;
            }
            int subscribed = PyDict_Contains(self->subscribers, key);
            Py_DECREF(key);
            if (subscribed < 0) {
                result = -1;
                break;
            }
            if (!subscribed) {
                pos += len + 1;
                continue;
            }
            drive_t *dv = id == self->drv[0].cob_id ? &self->drv[0] : id == self->drv[1].cob_id ? &self->drv[1] : NULL;
            if (dv == NULL || !tpdo_line(dv, line, len)) {
                result = 1;
                break;
            }
            if (self->trace_on) {
                /* the frame as the traced notify records it (its data decoded once more) */
                unsigned char data[8];
                int dlc = line[4] - '0';
                for (int i = 0; i < dlc; i++) data[i] = (unsigned char)(hexval(line[5 + 2 * i]) << 4 | hexval(line[6 + 2 * i]));
                trace_frame(self, monotonic_s(), (uint32_t)id, self->trace_rx_flags, data, dlc);
            }
            pos += len + 1;
        }
        if (result == 1 && pos < n) {
            *rest = PyBytes_FromStringAndSize((const char *)buf + pos, n - pos);
            if (*rest == NULL) result = -1;
        }
    }
    /* the lock is released with no exception pending (a call with one set is a
     * SystemError): the error of the reception is kept aside and restored */
    PyObject *et = NULL, *ev = NULL, *tb = NULL;
    if (result < 0) PyErr_Fetch(&et, &ev, &tb);
    PyObject *r = PyObject_CallMethodNoArgs(self->lock, s_release);
    if (result < 0) {
        Py_XDECREF(r);
        PyErr_Restore(et, ev, tb);
        Py_CLEAR(*rest);
        return -1;
    }
    if (r == NULL) {
        Py_CLEAR(*rest);
        return -1;
    }
    Py_DECREF(r);
    if (result == 1 && *rest != NULL) {
        PyObject *u = PyObject_CallOneArg(self->unread, *rest);
        Py_CLEAR(*rest);
        if (u == NULL) return -1;
        Py_DECREF(u);
    }
    return result;
}

/* current_to_target_torque: 0 ok (torque, clamped), -1 NaN */
static int to_torque(double current, const drive_t *dv, long *torque, int *clamped) {
    double x = current * dv->gain, limit = dv->limit;
    if (x >= limit) {
        *torque = (long)limit;
        *clamped = x > limit;
    } else if (x <= -limit) {
        *torque = -(long)limit;
        *clamped = x < -limit;
    } else if (x >= 0.0) {
        *torque = (long)(x + 0.5);
        *clamped = 0;
    } else if (x < 0.0) {
        *torque = -(long)(0.5 - x);
        *clamped = 0;
    } else {
        return -1;
    }
    return 0;
}

static void pack(drive_t *dv, long torque) {
    dv->rpdo[0] = 0x0F;
    dv->rpdo[1] = 0x00;
    dv->rpdo[2] = (unsigned char)(torque & 0xFF);
    dv->rpdo[3] = (unsigned char)((torque >> 8) & 0xFF);
    double *s = dv->st.d;
    s[D_SYNCS] += 1.0;
    long long k = (long long)s[D_PACKED];
    s[D_RING + k % RING] = (double)torque;
    s[D_PACKED] = (double)(k + 1);
}

static int set_samples(Cycle *self, long long k) {
    PyObject *v = PyLong_FromLongLong(k);
    if (v == NULL) return -1;
    int r = PyObject_SetAttr(self->stats, s_samples, v);
    Py_DECREF(v);
    return r;
}

static int injection_active(Cycle *self) {
    PyObject *objs[2] = {self->inj_az, self->inj_el};
    for (int i = 0; i < 2; i++) {
        PyObject *a = PyObject_GetAttr(objs[i], s_active);
        if (a == NULL) return -1;
        int on = PyObject_IsTrue(a);
        Py_DECREF(a);
        if (on) return on;
    }
    return 0;
}

/* how many whole rate datagrams of status 0 with the next counters one read
 * brought (nothing else with them), or 0: the Python cycle takes the read */
static int whole_datagrams(const unsigned char *chunk, ssize_t got, double last_counter) {
    if (got <= 0 || got % DATAGRAM != 0 || got >= FD_READ_BYTES || last_counter < 0.0) return 0;
    int m = (int)(got / DATAGRAM), last = (int)last_counter;
    for (int i = 0; i < m; i++) {
        const unsigned char *p = chunk + (size_t)i * DATAGRAM;
        if (p[0] != RATE_ID || !crc_ok(p) || p[10] != 0 || p[11] != ((last + 1 + i) & 0xFF)) return 0;
    }
    return m;
}

/* a backlog of m datagrams read at t_read, timed as the Python cycle times it
 * (pend_ts): a period before the read per sample read behind it, no later than
 * a period after the previous one; 0 with one stale (its stall's bookkeeping:
 * the Python cycle takes the whole read) */
static int time_backlog(Cycle *self, int m, double t_read, double t_prev) {
    for (int i = 0; i < m; i++) {
        double ts = t_read - (double)(m - 1 - i) * self->T;
        double t_next = t_prev + self->T;
        if (t_next < ts) ts = t_next;
        if (t_read - ts > self->stale_after_s) return 0;
        self->pend_ts[i] = ts;
        t_prev = ts;
    }
    return 1;
}

/* the datagrams of a backlog not yet acted on, for take_backlog() (the gyro queues them) */
static int keep_rest(Cycle *self) {
    if (self->pend_n <= 0) return 0;
    Py_CLEAR(self->rest);
    self->rest = PyBytes_FromStringAndSize((const char *)self->chunk + (size_t)self->pend_at * DATAGRAM,
                                           (Py_ssize_t)self->pend_n * DATAGRAM);
    if (self->rest == NULL) return -1; /* the MemoryError ends the run; the count says what was left */
    self->rest_t_read = self->pend_t_read;
    self->pend_n = 0;
    return 0;
}

static PyObject *Cycle_take_backlog(Cycle *self, PyObject *unused) {
    if (self->rest == NULL) Py_RETURN_NONE;
    PyObject *r = Py_BuildValue("(Od)", self->rest, self->rest_t_read);
    Py_CLEAR(self->rest);
    return r;
}

#define RETURN(code)                                 \
    do {                                             \
        result = (code);                             \
        goto out;                                    \
    } while (0)

static PyObject *Cycle_run(Cycle *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "run(n_samples) takes one argument");
        return NULL;
    }
    double n_samples = PyFloat_AsDouble(args[0]);
    if (n_samples == -1.0 && PyErr_Occurred()) return NULL;
    double *L = self->loop.d, *G = self->gyro.d, *X = self->ctrl.d, *P = self->pair.d;
    double *ctl = self->control.d, *lat = self->latencies.d, *sq = self->sum_sq.d, *lr = self->last_rate.d;
    Py_ssize_t n_lat = self->latencies.view.len / 8;
    const int n = self->n, w = n + 2;
    double *x = X, *cx = X + n + C_CX, *ul = X + n + C_UL, *ua = X + n + C_UA, *lo = X + n + C_LO,
           *hi = X + n + C_HI, *sat = X + n + C_SAT;
    double xn[256];
    drive_t *az = &self->drv[0], *el = &self->drv[1];
    unsigned char *text = (unsigned char *)PyByteArray_AS_STRING(self->text_obj);
    PyObject *bytes_out = NULL;
    int result = R_BOUNDARY;
    long long cycles = 0;
    if (n > 256) {
        PyErr_SetString(PyExc_ValueError, "fast cycle: at most 256 controller states");
        return NULL;
    }
    Py_CLEAR(self->rest); /* a backlog's rest not taken after the last run is older than what comes */
    self->pend_n = 0;
    for (;;) {
        long long k = (long long)L[L_K];
        /* Ctrl-C / SIGTERM: their handlers run only in Python code, which a
         * traceless cycle does not reach for up to max_cycles: run them now */
        if (PyErr_CheckSignals() < 0) goto error;
        /* the Python loop's condition and the boundary's checks, before anything is read */
        if (!(L[L_K] < n_samples) || ctl[0] != 0.0 || L[L_K] >= ctl[1]) RETURN(R_BOUNDARY);
        if (az->st.d[D_USABLE] == 0.0 || el->st.d[D_USABLE] == 0.0) RETURN(R_BOUNDARY);
        /* the owners' periodic refresh waits for the end of a backlog (at most
         * BACKLOG_MAX cycles more): its rest would go to the Python cycle */
        if (cycles >= self->max_cycles && self->pend_n == 0) RETURN(R_AGAIN);
        cycles++;
        const unsigned char *p;
        double t_read, t_sample;
        if (self->pend_n > 0) {
            /* the next datagram of a backlog: the Python cycle's wait returns at once
             * for a queued sample, and it looks at the injection after its read */
            int inj = injection_active(self);
            if (inj < 0) goto error;
            if (inj) RETURN(R_BOUNDARY); /* the rest goes back to the gyro's queue (take_backlog) */
            p = self->chunk + (size_t)self->pend_at * DATAGRAM;
            t_read = self->pend_t_read;
            t_sample = self->pend_ts[self->pend_at];
            self->pend_at++;
            self->pend_n--;
        } else {
        /* wait_for_input, then read: the Stim300Gyro's descriptor path */
        unsigned char *chunk = self->chunk;
        ssize_t got;
        int err, timed_out = 0, interrupted = 0;
        double due = L[L_DUE], spin = self->spin_s, timeout = L[L_TIMEOUT];
        int fd = self->gyro_fd, waited = G[G_WAITED] != 0.0;
        Py_BEGIN_ALLOW_THREADS
        if (self->use_wait && !fd_ready(fd)) {
            waited = 1;
            double remaining = (due - spin) - monotonic_s();
            if (remaining > 0.0) interrupted = select_for(fd, remaining);
            while (!interrupted && !fd_ready(fd) && monotonic_s() < due + spin) {
            }
        }
        got = interrupted ? -1 : read(fd, chunk, FD_READ_BYTES);
        err = interrupted ? EINTR : errno;
        /* nothing there (a raw tty's 0 bytes, or EAGAIN): wait for it, up to the timeout (the read's select) */
        if (!interrupted && (got == 0 || (got < 0 && (err == EAGAIN || err == EWOULDBLOCK)))) {
            waited = 1;
            double deadline = monotonic_s() + timeout;
            for (;;) {
                double remaining = deadline - monotonic_s();
                if (remaining <= 0.0) {
                    timed_out = 1;
                    break;
                }
                if (select_for(fd, remaining)) {
                    interrupted = 1;
                    got = -1;
                    break;
                }
                got = read(fd, chunk, FD_READ_BYTES);
                err = errno;
                if (got > 0 || (got < 0 && err != EAGAIN && err != EWOULDBLOCK)) break;
            }
        }
        Py_END_ALLOW_THREADS
        G[G_WAITED] = waited;
        if (interrupted) {
            if (PyErr_CheckSignals() < 0) goto error; /* KeyboardInterrupt: the loop's safe stop */
            RETURN(R_BOUNDARY);                       /* a signal that raised nothing: Python reads on */
        }
        if (timed_out) RETURN(R_TIMEOUT);
        if (got < 0) RETURN(R_BOUNDARY); /* a read error: the Python read raises it */
        p = chunk;
        int m = whole_datagrams(chunk, got, G[G_LAST_COUNTER]);
        /* the Python cycle looks at the scheduled calls and the injection after its read: a
         * call scheduled or a signal set meanwhile (while this waited) applies to this sample */
        int inj = injection_active(self);
        if (inj < 0) goto error;
        int ours = !inj && L[L_K] < ctl[1] && m > 0;
        if (ours) {
            t_read = monotonic_s();
            ours = m == 1 || time_backlog(self, m, t_read, L[L_T_PREV]);
        }
        if (!ours) {
            bytes_out = PyBytes_FromStringAndSize((const char *)chunk, got);
            if (bytes_out == NULL) goto error;
            RETURN(R_GYRO);
        }
        if (m == 1) {
            t_sample = t_read; /* the loop: arrival = the read, no lost sample, status 0, fresh */
        } else {
            t_sample = self->pend_ts[0];
            self->pend_t_read = t_read;
            self->pend_at = 1;
            self->pend_n = m - 1;
        }
        }
        int counter = p[11]; /* ident, 3 x 3 rate bytes, status, counter */
        /* the parser's feed_rate (feed for a backlog) and the gyro's sample */
        G[G_BYTES] += DATAGRAM;
        G[G_DATAGRAM_BYTES] += DATAGRAM;
        G[G_LAST_COUNTER] = counter;
        G[G_SAMPLES] += 1.0;
        G[G_WAITED] = 0.0;
        int32_t raw[3];
        for (int c = 0; c < 3; c++) {
            const unsigned char *f = p + 1 + 3 * c;
            raw[c] = (int32_t)(int16_t)(f[0] << 8 | f[1]) * 256 + f[2];
        }
        double rate_az = (double)raw[self->az_ch] * self->az_scale;
        double rate_el = (double)raw[self->el_ch] * self->el_scale;
        double age = t_read - t_sample;
        L[L_T_PREV] = t_sample;
        L[L_DUE] = t_sample + self->T;
        L[L_TIMEOUT] = self->gyro_timeout_s;
        L[L_N_GYRO] += 1.0;
        double e_az = 0.0 - (rate_az + 0.0);
        double e_el = 0.0 - (rate_el + 0.0);
        /* output_values: u = C x + D e (C x formed with the state), the clamp */
        double e[2] = {e_az, e_el};
        int limited = 0;
        for (int i = 0; i < 2; i++) {
            const double *row = self->M + (size_t)(n + i) * w + n;
            double u = cx[i] + row[0] * e[0];
            u = u + row[1] * e[1];
            ul[i] = u;
            double lw = lo[i], hw = hi[i];
            double a = (u >= lw || u != u) ? u : lw;
            if (a > hw || hw != hw) a = hw;
            ua[i] = a;
            int clamped = a != u;
            sat[i] = clamped;
            limited = limited || clamped;
            double lim = self->lim[i], st = self->step[i];
            double l2 = a - st, h2 = a + st;
            lo[i] = (l2 < -lim || lim != lim) ? -lim : l2;
            hi[i] = (h2 > lim || lim != lim) ? lim : h2;
        }
        X[n + C_LIMITED] = limited;
        X[n + C_E] = e[0];
        X[n + C_E + 1] = e[1];
        X[n + C_PENDING] = 1.0; /* until the next state is formed, after the command */
        double u_az = ua[0], u_el = ua[1];
        L[L_U_AZ] = u_az;
        L[L_U_EL] = u_el;
        /* send_currents: the two packs, the heartbeat's countdown, the text, one write */
        long tq_az, tq_el;
        int cl_az, cl_el;
        /* a drive blocked meanwhile (by another thread) or a NaN: nothing packed, the pair's
         * send_currents checks, packs and raises as it does */
        if (az->blocked.d[0] != 0.0 || el->blocked.d[0] != 0.0) RETURN(R_SEND);
        if (to_torque(u_az, az, &tq_az, &cl_az) < 0 || to_torque(u_el, el, &tq_el, &cl_el) < 0) RETURN(R_SEND);
        P[P_CLAMPED_AZ] = cl_az;
        pack(az, tq_az);
        P[P_CLAMPED_EL] = cl_el;
        pack(el, tq_el);
        int heartbeat = 0, counted = 0;
        double countdown = P[P_COUNTDOWN] - 1.0;
        if (countdown != 0.0) {
            P[P_COUNTDOWN] = countdown;
        } else {
            P[P_COUNTDOWN] = (double)self->hb_every;
            P[P_HEARTBEATS] += 1.0;
            heartbeat = P[P_HB_ON] != 0.0;
            counted = 1;
        }
        if (self->live != NULL) {
            /* the pair's heartbeat watch looks at these from its thread: cycles run, heartbeats go */
            PyObject *v = PyLong_FromDouble(P[P_COUNTDOWN]);
            if (v == NULL || PyObject_SetAttr(self->live, self->live_countdown, v) < 0) {
                Py_XDECREF(v);
                goto error;
            }
            Py_DECREF(v);
            if (counted) {
                v = PyLong_FromDouble(P[P_HEARTBEATS]);
                if (v == NULL || PyObject_SetAttr(self->live, self->live_heartbeats, v) < 0) {
                    Py_XDECREF(v);
                    goto error;
                }
                Py_DECREF(v);
            }
        }
        for (int d = 0; d < 2; d++) {
            unsigned char *t = text + self->slot[d];
            const unsigned char *data = self->drv[d].rpdo;
            for (int i = 0; i < 4; i++) {
                t[2 * i] = HEX[data[i] >> 4];
                t[2 * i + 1] = HEX[data[i] & 15];
            }
        }
        Py_ssize_t len = heartbeat ? self->n_all : self->n_plain;
        ssize_t wrote = write(self->can_fd, text, (size_t)len);
        if (wrote != len) {
            int werr = errno;
            if (wrote < 0 && (werr == EAGAIN || werr == EWOULDBLOCK)) wrote = 0;
            PyObject *r = PyObject_CallFunction(self->write_rest, "nii", (Py_ssize_t)(wrote < 0 ? 0 : wrote),
                                                heartbeat, wrote < 0 ? werr : 0);
            if (r == NULL) goto error;
            Py_DECREF(r);
        }
        if (self->trace_on) trace_sent(self, heartbeat);
        double latency = monotonic_s() - t_sample;
        /* update_state: x+ = A x + B e (+ H (u_applied - u) when limited), then C x+ */
        for (int j = 0; j < n; j++) {
            const double *row = self->M + (size_t)j * w;
            double acc = row[0] * x[0];
            for (int i = 1; i < n; i++) acc = acc + row[i] * x[i];
            acc = acc + row[n] * e[0];
            acc = acc + row[n + 1] * e[1];
            xn[j] = acc;
        }
        if (limited) {
            double du0 = ua[0] - ul[0], du1 = ua[1] - ul[1];
            for (int j = 0; j < n; j++) {
                double h = self->H[2 * j] * du0;
                h = h + self->H[2 * j + 1] * du1;
                xn[j] = xn[j] + h;
            }
        }
        memcpy(x, xn, sizeof(double) * n);
        X[n + C_PENDING] = 0.0;
        for (int i = 0; i < 2; i++) {
            const double *row = self->M + (size_t)(n + i) * w;
            double acc = row[0] * x[0];
            for (int j = 1; j < n; j++) acc = acc + row[j] * x[j];
            cx[i] = acc;
        }
        if (!self->use_wait) {
            Py_BEGIN_ALLOW_THREADS /* hand_over_gil */
            Py_END_ALLOW_THREADS
        }
        /* saturation, as the loop counts it */
        int lim_az = az->st.d[D_LIMIT] != 0.0, lim_el = el->st.d[D_LIMIT] != 0.0;
        int sat_az = sat[0] != 0.0 || lim_az, sat_el = sat[1] != 0.0 || lim_el;
        if (sat_az || sat_el) {
            L[L_SATURATED] += 1.0;
            if (lim_az || lim_el) {
                L[L_DRIVE_LIMITED] += 1.0;
                L[L_DRIVE_LIMITED_AZ] += lim_az;
                L[L_DRIVE_LIMITED_EL] += lim_el;
            }
            if (L[L_SAT_SINCE] < 0.0) {
                L[L_SAT_SINCE] = L[L_N_GYRO];
            } else if (L[L_N_GYRO] - L[L_SAT_SINCE] >= (double)self->max_sat) {
                RETURN(R_SATURATED);
            }
        } else {
            L[L_SAT_SINCE] = -1.0;
        }
        L[L_SQ_AZ] = L[L_SQ_AZ] + e_az * e_az;
        L[L_SQ_EL] = L[L_SQ_EL] + e_el * e_el;
        sq[0] = L[L_SQ_AZ];
        sq[1] = L[L_SQ_EL];
        lr[0] = rate_az;
        lr[1] = rate_el;
        L[L_LAST_LATENCY] = latency;
        lat[k % n_lat] = latency;
        if (self->rec_room != Py_None) {
            double row[ROW_WIDTH] = {t_sample, (double)counter, rate_az, rate_el, 0.0, 0.0, 0.0, 0.0,
                                     e_az, e_el, ul[0], ul[1], u_az, u_el, (double)sat_az, (double)sat_el,
                                     latency, 0.0, 0.0, age, 0.0};
            if (rec_row(self, row) < 0) goto error;
        }
        /* the sample is counted with its row, before any Python code runs (the
         * recorder's, below): an exception there leaves row and count equal */
        L[L_K] = (double)(k + 1);
        if (set_samples(self, k + 1) < 0) goto error;
        if (self->block_held && self->rec_rows == self->rec_room_rows && rec_flush(self) < 0) goto error;
        /* receive(): the link's reception, then the TPDO1 watchdog */
        PyObject *rest = NULL;
        int rx = receive(self, &rest);
        if (rx < 0) goto error;
        if (rx) RETURN(R_RECEIVE);
        double now = monotonic_s();
        L[L_NOW] = now;
        for (int d = 0; d < 2; d++) {
            double *s = self->drv[d].st.d;
            if (s[D_SYNCS] < self->drv[d].every) {
                s[D_DUE] = NAN;
            } else if (isnan(s[D_DUE])) {
                s[D_DUE] = now;
            } else if (self->drv[d].timeout_s != 0.0 && now - s[D_DUE] > self->drv[d].timeout_s) {
                RETURN(R_WATCH);
            }
        }
        /* receive()'s checks: a block set meanwhile raises there (the pair's watch) */
        if (az->blocked.d[0] != 0.0 || el->blocked.d[0] != 0.0) RETURN(R_WATCH);
    }
out:
    if (keep_rest(self) < 0) goto error;
    if (rec_flush(self) < 0) goto error; /* the rows are still flushed there */
    if (bytes_out == NULL) {
        bytes_out = Py_None;
        Py_INCREF(bytes_out);
    }
    return Py_BuildValue("(iN)", result, bytes_out);
error:
    Py_XDECREF(bytes_out);
    {
        PyObject *et, *ev, *tb;
        PyErr_Fetch(&et, &ev, &tb);
        if (keep_rest(self) < 0) PyErr_Clear();
        if (rec_flush(self) < 0) PyErr_Clear();
        PyErr_Restore(et, ev, tb);
    }
    return NULL;
}

static PyMethodDef Cycle_methods[] = {
    {"run", (PyCFunction)(void (*)(void))Cycle_run, METH_FASTCALL,
     "run(n_samples) -> (code, bytes or None): steady-state cycles until the Python cycle must take over"},
    {"take_backlog", (PyCFunction)Cycle_take_backlog, METH_NOARGS,
     "take_backlog() -> (bytes, read time) or None: the datagrams of a backlog the last run() did not act on"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject CycleType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "rig.loop._fastcycle.Cycle",
    .tp_basicsize = sizeof(Cycle),
    .tp_dealloc = (destructor)Cycle_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The steady-state cycle of one run (see rig.loop.fastcycle).",
    .tp_methods = Cycle_methods,
    .tp_init = (initproc)Cycle_init,
    .tp_new = PyType_GenericNew,
};

static PyObject *names(const char **list) {
    Py_ssize_t n = 0;
    while (list[n]) n++;
    PyObject *t = PyTuple_New(n);
    if (t == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *s = PyUnicode_FromString(list[i]);
        if (s == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, s);
    }
    return t;
}

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastcycle",
                                    "The loop's steady-state cycle in C (see rig.loop.fastcycle).", -1, NULL};

PyMODINIT_FUNC PyInit__fastcycle(void) {
    make_crc_table();
    s_active = PyUnicode_InternFromString("active");
    s_acquire = PyUnicode_InternFromString("acquire");
    s_release = PyUnicode_InternFromString("release");
    s_samples = PyUnicode_InternFromString("samples");
    if (PyType_Ready(&CycleType) < 0) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    Py_INCREF(&CycleType);
    if (PyModule_AddObject(m, "Cycle", (PyObject *)&CycleType) < 0) return NULL;
    struct {
        const char *name;
        const char **list;
    } layouts[] = {{"LOOP_STATE", loop_fields}, {"GYRO_STATE", gyro_fields}, {"PAIR_STATE", pair_fields},
                   {"DRIVE_STATE", drive_fields}, {"CONTROLLER_STATE", ctrl_fields}};
    for (size_t i = 0; i < sizeof layouts / sizeof layouts[0]; i++) {
        PyObject *t = names(layouts[i].list);
        if (t == NULL || PyModule_AddObject(m, layouts[i].name, t) < 0) return NULL;
    }
    if (PyModule_AddIntConstant(m, "RING", RING) < 0) return NULL;
    if (PyModule_AddStringConstant(m, "TRACE_RECORD_FORMAT", TRACE_RECORD_FORMAT) < 0) return NULL;
    if (PyModule_AddIntConstant(m, "TRACE_FRAMES", TRACE_FRAMES) < 0) return NULL;
    const char *codes[] = {"BOUNDARY", "AGAIN", "GYRO", "TIMEOUT", "SEND", "SATURATED", "RECEIVE", "WATCH"};
    for (int i = 0; i < 8; i++)
        if (PyModule_AddIntConstant(m, codes[i], i) < 0) return NULL;
    return m;
}
