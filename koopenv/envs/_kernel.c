/*
 * Compiled decision period of koopenv/SpeedAdvisory-v0 for closed-form (Koopman) seats.
 *
 * The numpy code of koopenv.envs.fleet (Fleet._plan, Fleet._integrate with the stop guard of
 * koopenv.envs.seats.StopGuard, SpeedStepper's RK4) and koopenv.envs.physics.period_energy
 * is the specification; this file does the same operations in the same order, car by car
 * and sample by sample, so the results are the same to the last bit (tests/envs/test_kernel.py
 * checks it; build with -ffp-contract=off so that no multiply-add is fused). Sums over the
 * samples of a period use numpy's pairwise summation (pairwise_sum below), the order in which
 * numpy's sum(axis=1) adds them.
 *
 * Python interface (see koopenv/envs/kernel.py):
 *     road = Road(consts, grade, slope, limits, stop_pos, light_pos, cycle, green, yellow,
 *                 offset, ocv_soc, ocv_v, exponents, k_steps)
 *     crossed = road.step(mask, u, v_adv, rows, gains, s, v, f, t, clock, soc, arrived, stop_idx,
 *                         light_idx, dwell, dwell_req, decision, guarded, vs, fs, dts, sums)
 * CONSTANTS lists the names of consts in order.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif

#define CONSTANT_LIST(X) \
    X(DT) X(A_RL) X(B_RL) X(C_RL) X(INV_M) X(M_EFF) X(MG) X(F_MIN) X(F_ADH) X(P_MAX) \
    X(STANDOFF) X(B_ENV) X(K_ENV) X(EMERG) X(YTHR) X(STOP_ZONE) X(STOPPED) X(CREEP_SPEED) \
    X(LENGTH) \
    X(FINISH) X(TOL) X(INV_SV) X(INV_SF) X(SF) \
    X(REGEN_FRACTION) X(INV_REGEN_FADE) X(REGEN_MAX_FORCE) X(REGEN_MAX_POWER) X(ETA_M) \
    X(ETA_EVT) X(AUX) X(CHARGE_P) X(ENG_MIN) X(ENG_MAX) X(GEN_EFF) X(BEST_P) X(WILLANS) \
    X(IDLE_FUEL) X(FRICTION) X(Q_LHV) X(S_EQ) X(MOTOR_MAX) X(GEN_MAX) X(BATT_DIS) \
    X(BATT_CHG) X(R_BATT) X(SOC_MIN) X(SOC_MAX) X(CAPACITY)

#define AS_ENUM(name) K_##name,
enum { CONSTANT_LIST(AS_ENUM) N_CONSTANTS };
#define AS_NAME(name) #name,
static const char *constant_names[] = { CONSTANT_LIST(AS_NAME) };

/* Batches at least this large are split over OpenMP threads (when built with OpenMP; the
   results do not depend on it: every car is computed alone). Below it one thread does them
   all: on 2 cores with another process busy on one of them, two threads made N = 64 cars
   3x and N = 512 2x slower than one thread (a thread that loses its core stalls the others
   at the end of every period), while their gain on an idle machine was at most 1.4x; at
   N = 1024 two threads ran at 0.6-0.8x of one under the same load (1.0x with
   OMP_WAIT_POLICY=PASSIVE) and 1.45x of one on an idle machine. The cars are handed out
   in chunks of PARALLEL_CHUNK_CARS as threads come free (not in equal shares up front), so
   a thread that loses its core delays only its chunk, not half the batch. */
#define PARALLEL_MIN_CARS 1024
#define PARALLEL_CHUNK_CARS 16

enum { SUM_FUEL, SUM_BATT, SUM_EQF, SUM_DSOC, SUM_ICE, SUM_RED, SUM_STOP, SUM_SPEEDING,
       SUM_DT, SUM_GAP, N_SUMS };

typedef struct {
    PyObject_HEAD
    double c[N_CONSTANTS];
    double *grade, *slope, *limits, *stop_pos, *light_pos, *cycle, *green, *yellow, *offset;
    double *ocv_soc, *ocv_v;
    long *expo;                   /* (n_obs, 2) exponents of (v, F) */
    Py_ssize_t n_grade, n_limits, n_stops, n_lights, n_ocv, n_obs, k;
} RoadObject;

/* ------------------------------------------------------------------------ numpy's rules */
static inline double np_max(double a, double b) { return (a >= b || a != a) ? a : b; }
static inline double np_min(double a, double b) { return (a <= b || a != a) ? a : b; }

static inline double py_mod(double a, double b)
{   /* numpy's remainder (npy_divmod): the sign of the divisor */
    double mod = fmod(a, b);
    if (mod != 0.0) {
        if ((b < 0) != (mod < 0))
            mod += b;
    } else {
        mod = copysign(0.0, b);
    }
    return mod;
}

static double pairwise_sum(const double *a, Py_ssize_t n)
{   /* numpy's pairwise summation (loops_utils.h), blocks of at most 128 */
    if (n < 8) {
        double res = 0.0;
        for (Py_ssize_t i = 0; i < n; i++)
            res += a[i];
        return res;
    }
    if (n <= 128) {
        double r[8];
        Py_ssize_t i;
        for (int j = 0; j < 8; j++)
            r[j] = a[j];
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++)
                r[j] += a[i + j];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++)
            res += a[i];
        return res;
    }
    Py_ssize_t n2 = n / 2;
    n2 -= n2 % 8;
    return pairwise_sum(a, n2) + pairwise_sum(a + n2, n - n2);
}

static inline double row_sum(const double *a, Py_ssize_t n) { return 0.0 + pairwise_sum(a, n); }

static double interp(double x, const double *xp, const double *fp, Py_ssize_t n)
{   /* numpy.interp for one point (clamped at both ends) */
    if (!(x >= xp[0]))
        return x != x ? x : fp[0];
    if (x >= xp[n - 1])
        return x == xp[n - 1] ? fp[n - 1] : fp[n - 1];
    Py_ssize_t lo = 0, hi = n - 1;
    while (hi - lo > 1) {
        Py_ssize_t mid = (lo + hi) / 2;
        if (xp[mid] <= x) lo = mid; else hi = mid;
    }
    if (x == xp[lo])
        return fp[lo];
    double slope = (fp[lo + 1] - fp[lo]) / (xp[lo + 1] - xp[lo]);
    double res = slope * (x - xp[lo]) + fp[lo];
    if (res != res) {
        res = slope * (x - xp[lo + 1]) + fp[lo + 1];
        if (res != res && fp[lo] == fp[lo + 1])
            res = fp[lo];
    }
    return res;
}

/* ------------------------------------------------------------------------ the road */
static int light_phase(const RoadObject *r, Py_ssize_t li, double t_sig)
{   /* StopGuard.phase_only of one car: 0 green, 1 yellow, 2 red */
    if (li >= r->n_lights)
        return 0;
    double cyc = r->cycle[li];
    double tau = py_mod(t_sig - r->offset[li], cyc);
    if (tau >= cyc)
        tau = tau - cyc;
    if (tau < r->green[li])
        return 0;
    return tau < r->green[li] + r->yellow[li] ? 1 : 2;
}

static inline double grade_force(const RoadObject *r, double s)
{   /* Fleet._grade_force: m g sin(theta) from the 1 m grade table */
    long gi = (long)s;
    gi = gi < 0 ? 0 : (gi < r->n_grade ? gi : (long)r->n_grade - 1);
    double g = r->grade[gi] + (s - (double)gi) * r->slope[gi];
    return r->c[K_MG] * g / sqrt(1.0 + g * g);
}

static inline double accel(const double *c, double na, double v)
{   /* SpeedStepper._accel: (net - A - v (B + C v)) / m_eff */
    return (na - v * (c[K_B_RL] + c[K_C_RL] * v)) * c[K_INV_M];
}

static inline double rk4_speed(const double *c, double v, double net)
{   /* koopenv.vehicle.step_speed (SpeedStepper.step) over one sample */
    if (v <= 0.0 && net <= c[K_A_RL])
        return 0.0;
    double dt = c[K_DT], na = net - c[K_A_RL];
    double v0 = v > 0.0 ? v : 0.0;
    double k1 = accel(c, na, v0);
    double vs = k1 * (0.5 * dt) + v0;
    vs = vs > 0.0 ? vs : 0.0;
    double k2 = accel(c, na, vs);
    vs = k2 * (0.5 * dt) + v0;
    vs = vs > 0.0 ? vs : 0.0;
    double k3 = accel(c, na, vs);
    vs = k3 * dt + v0;
    vs = vs > 0.0 ? vs : 0.0;
    double k4 = accel(c, na, vs);
    double out = v0 + ((((k1 + k2 * 2.0) + k3 * 2.0) + k4) * (dt / 6.0));
    return out > 0.0 ? out : 0.0;
}

static inline int battery_ok(const double *c, double p, double u2, int low, int high)
{   /* physics._battery_ok */
    int ok = p <= c[K_BATT_DIS];
    ok &= p >= -c[K_BATT_CHG];
    ok &= u2 - (4.0 * c[K_R_BATT]) * p >= 0.0;
    if (low)
        ok &= p <= 0.0;
    if (high)
        ok &= p >= 0.0;
    return ok;
}

/* One car's period energy (physics.period_energy on its row of samples). */
static void car_energy(const double *c, const double *tf, const double *tv, const double *tdt,
                       Py_ssize_t k, double soc, double u_oc, double *work, double *sums)
{
    double *fuel = work, *ice = work + k, *batt = work + 2 * k, *cur = work + 3 * k;
    double u2 = u_oc * u_oc, r = c[K_R_BATT], q = c[K_Q_LHV], eta_m = c[K_ETA_M];
    double eta_evt = c[K_ETA_EVT], kk = c[K_S_EQ] / q;
    int low = soc <= c[K_SOC_MIN], high = soc >= c[K_SOC_MAX];
    for (Py_ssize_t j = 0; j < k; j++) {
        double v = tv[j], dt = tdt[j];
        double p_wheel = tf[j] * v;
        double p_trac = np_max(p_wheel, 0.0);
        double p_regen = np_min(p_wheel, 0.0) * c[K_REGEN_FRACTION];
        double speed = fabs(v);
        double fade = np_min(speed * c[K_INV_REGEN_FADE], 1.0);
        double limit = speed * c[K_REGEN_MAX_FORCE];
        limit = np_min(limit * fade, c[K_REGEN_MAX_POWER]);
        p_regen = np_max(p_regen, -limit);
        double regen_elec = p_regen * eta_m;
        double pb_off = ((p_trac / eta_m) + regen_elec) + c[K_AUX];
        double p_eng = p_trac / eta_evt + c[K_CHARGE_P];
        p_eng = np_min(np_max(p_eng, c[K_ENG_MIN]), c[K_ENG_MAX]);
        double p_ice_wheel = np_min(p_eng * eta_evt, p_trac);
        double p_drive_on = p_trac - p_ice_wheel;
        double p_gen = (p_eng - p_ice_wheel / eta_evt) * c[K_GEN_EFF];
        double pb_on = (((p_drive_on / eta_m) + regen_elec) - p_gen) + c[K_AUX];
        double x = p_eng / c[K_BEST_P];
        double fuel_on = p_eng / c[K_WILLANS] + c[K_IDLE_FUEL];
        fuel_on = (fuel_on + (x * c[K_FRICTION]) * x) / q;
        int ok_off = p_trac <= c[K_MOTOR_MAX];
        ok_off &= battery_ok(c, pb_off, u2, low, high);
        int ok_on = p_drive_on <= c[K_MOTOR_MAX];
        ok_on &= p_gen <= c[K_GEN_MAX];
        ok_on &= battery_ok(c, pb_on, u2, low, high);
        int on = (pb_on * kk + fuel_on) < pb_off * kk;
        on = (on & ok_on) | !ok_off;
        double p_batt = on ? pb_on : pb_off;
        double disc = np_max(u2 - p_batt * (4.0 * r), 0.0);
        disc = sqrt(disc) + u_oc;
        fuel[j] = (on ? fuel_on * 1.0 : fuel_on * 0.0) * dt;
        ice[j] = (on ? 1.0 : 0.0) * dt;
        batt[j] = p_batt * dt;
        cur[j] = ((p_batt * 2.0) / disc) * dt;
    }
    double fuel_g = row_sum(fuel, k), batt_j = row_sum(batt, k);
    sums[SUM_FUEL] = fuel_g;
    sums[SUM_BATT] = batt_j;
    sums[SUM_EQF] = fuel_g + kk * batt_j;
    sums[SUM_DSOC] = -row_sum(cur, k) / c[K_CAPACITY];
    sums[SUM_ICE] = row_sum(ice, k);
}

/* ------------------------------------------------------------------------ buffers */
typedef struct { Py_buffer view; int held; } Buf;

static int get_buf(PyObject *obj, Buf *b, char kind, Py_ssize_t count, int writable,
                   const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &b->view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "kernel: %s must be a C-contiguous%s array", name,
                     writable ? " writable" : "");
        return -1;
    }
    b->held = 1;
    const char *fmt = b->view.format ? b->view.format : "B";
    if (*fmt == '<' || *fmt == '=' || *fmt == '@')
        fmt++;
    Py_ssize_t size = b->view.itemsize;
    int ok;
    switch (kind) {
    case 'd': ok = fmt[0] == 'd' && size == 8; break;
    case 'i': ok = (fmt[0] == 'l' || fmt[0] == 'q') && size == 8; break;
    case 'b': ok = fmt[0] == 'b' && size == 1; break;
    default: ok = fmt[0] == '?' && size == 1; break;
    }
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "kernel: %s has format '%s', expected %s", name, fmt,
                     kind == 'd' ? "float64" : kind == 'i' ? "int64" : kind == 'b' ? "int8"
                                                                     : "bool");
        return -1;
    }
    if (count >= 0 && b->view.len != count * size) {
        PyErr_Format(PyExc_ValueError, "kernel: %s has %zd items, expected %zd", name,
                     b->view.len / size, count);
        return -1;
    }
    return 0;
}

static void release(Buf *bufs, int n)
{
    for (int i = 0; i < n; i++)
        if (bufs[i].held)
            PyBuffer_Release(&bufs[i].view);
}

static double *copy_table(PyObject *obj, Py_ssize_t *n, const char *name)
{
    Buf b = {0};
    if (get_buf(obj, &b, 'd', -1, 0, name) < 0) {
        release(&b, 1);
        return NULL;
    }
    *n = b.view.len / 8;
    double *out = PyMem_Malloc((*n > 0 ? *n : 1) * sizeof(double));
    if (out == NULL)
        PyErr_NoMemory();
    else
        memcpy(out, b.view.buf, b.view.len);
    release(&b, 1);
    return out;
}

/* ------------------------------------------------------------------------ Road type */
static void Road_dealloc(RoadObject *self)
{
    double **tables[] = {&self->grade, &self->slope, &self->limits, &self->stop_pos,
                         &self->light_pos, &self->cycle, &self->green, &self->yellow,
                         &self->offset, &self->ocv_soc, &self->ocv_v};
    for (size_t i = 0; i < sizeof(tables) / sizeof(tables[0]); i++)
        PyMem_Free(*tables[i]);
    PyMem_Free(self->expo);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Road_init(RoadObject *self, PyObject *args, PyObject *kwds)
{
    PyObject *consts, *t[11], *expo;
    Py_ssize_t k, n_consts, n_stops1, n_lights1, n_tmp;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOOOOn", &consts, &t[0], &t[1], &t[2], &t[3], &t[4],
                          &t[5], &t[6], &t[7], &t[8], &t[9], &t[10], &expo, &k))
        return -1;
    if (k < 1) {
        PyErr_SetString(PyExc_ValueError, "kernel: k_steps must be >= 1");
        return -1;
    }
    double *cv = copy_table(consts, &n_consts, "consts");
    if (cv == NULL)
        return -1;
    if (n_consts != N_CONSTANTS) {
        PyMem_Free(cv);
        PyErr_Format(PyExc_ValueError, "kernel: %zd constants, expected %d (CONSTANTS)",
                     n_consts, N_CONSTANTS);
        return -1;
    }
    memcpy(self->c, cv, sizeof(self->c));
    PyMem_Free(cv);
    Py_ssize_t n_green, n_yellow, n_offset, n_slope, n_ocv_v;
    self->grade = copy_table(t[0], &self->n_grade, "grade");
    self->slope = copy_table(t[1], &n_slope, "slope");
    self->limits = copy_table(t[2], &self->n_limits, "limits");
    self->stop_pos = copy_table(t[3], &n_stops1, "stop_pos");
    self->light_pos = copy_table(t[4], &n_lights1, "light_pos");
    self->cycle = copy_table(t[5], &n_tmp, "cycle");
    self->green = copy_table(t[6], &n_green, "green");
    self->yellow = copy_table(t[7], &n_yellow, "yellow");
    self->offset = copy_table(t[8], &n_offset, "offset");
    self->ocv_soc = copy_table(t[9], &self->n_ocv, "ocv_soc");
    self->ocv_v = copy_table(t[10], &n_ocv_v, "ocv_v");
    if (PyErr_Occurred())
        return -1;
    if (n_slope != self->n_grade || n_tmp != n_lights1 || n_green != n_lights1
        || n_yellow != n_lights1 || n_offset != n_lights1 || n_ocv_v != self->n_ocv
        || n_stops1 < 1 || n_lights1 < 1 || self->n_ocv < 2 || self->n_grade < 1
        || self->n_limits < 1) {
        PyErr_SetString(PyExc_ValueError, "kernel: inconsistent road tables");
        return -1;
    }
    self->n_stops = n_stops1 - 1;    /* the tables end with a sentinel at infinity */
    self->n_lights = n_lights1 - 1;
    Buf b = {0};
    if (get_buf(expo, &b, 'i', -1, 0, "exponents") < 0) {
        release(&b, 1);
        return -1;
    }
    self->n_obs = b.view.len / 16;
    self->expo = PyMem_Malloc((self->n_obs > 0 ? self->n_obs : 1) * 2 * sizeof(long));
    if (self->expo == NULL) {
        release(&b, 1);
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t i = 0; i < 2 * self->n_obs; i++) {
        self->expo[i] = (long)((int64_t *)b.view.buf)[i];
        if (self->expo[i] < 0 || self->expo[i] > 64) {
            release(&b, 1);
            PyErr_SetString(PyExc_ValueError, "kernel: exponents must be in 0..64");
            return -1;
        }
    }
    release(&b, 1);
    self->k = k;
    return 0;
}

static inline double power(double x, long n)
{   /* x ** n as repeated products: x, x x, (x x) x, ... */
    if (n == 0)
        return 1.0;
    double p = x;
    for (long i = 1; i < n; i++)
        p = p * x;
    return p;
}

/* The force commands of one car's period (Fleet._plan: rows @ psi_0 + gains u, scaled). */
static void car_plan(const RoadObject *r, double v, double f, double u, const double *rows,
                     const double *gains, double *psi, double *plan)
{
    const double *c = r->c;
    double vs = v * c[K_INV_SV], fs = f * c[K_INV_SF];
    for (Py_ssize_t j = 0; j < r->n_obs; j++) {
        long a = r->expo[2 * j], b = r->expo[2 * j + 1];
        psi[j] = a ? (b ? power(vs, a) * power(fs, b) : power(vs, a)) : (b ? power(fs, b) : 1.0);
    }
    double us = u * c[K_INV_SV];
    for (Py_ssize_t k = 0; k < r->k; k++) {
        const double *row = rows + k * r->n_obs;
        double acc = row[0] * psi[0];
        for (Py_ssize_t j = 1; j < r->n_obs; j++)
            acc = acc + row[j] * psi[j];
        plan[k] = (acc + us * gains[k]) * c[K_SF];
    }
}

enum { B_MASK, B_U, B_VADV, B_ROWS, B_GAINS, B_S, B_V, B_F, B_T, B_CLOCK, B_SOC, B_ARRIVED, B_STOP,
       B_LIGHT, B_DWELL, B_DWELL_REQ, B_DECISION, B_GUARDED, B_VS, B_FS, B_DTS, B_SUMS,
       N_BUFS };

/* The state and output arrays of one Road.step call. */
typedef struct {
    const char *mask, *guarded;
    char *arrived;
    const double *u, *v_adv, *rows, *gains, *clock, *soc, *dwell_req;
    double *S, *V, *F, *T, *DW, *VS, *FS, *DTS, *SUMS;
    int64_t *SI, *LI;
    int8_t *DEC;
} Arrays;

/* One car's period (Fleet._plan, Fleet._integrate, period_energy); returns whether it passed
   a light. work: 8 k + n_obs doubles of scratch. */
static int step_car(const RoadObject *self, const Arrays *A, Py_ssize_t i, double *work)
{
    const Py_ssize_t k = self->k, n_obs = self->n_obs;
    const double *c = self->c;
    const double dt = c[K_DT], half_dt = 0.5 * dt, inf = INFINITY;
    double *psi = work + 4 * k, *plan = psi + n_obs;
    double *tf = plan + k, *tv = tf + k, *gap = tv + k;
    const char *mask = A->mask, *guarded = A->guarded;
    char *arrived = A->arrived;
    const double *u = A->u, *v_adv = A->v_adv, *rows = A->rows, *gains = A->gains;
    const double *clock = A->clock, *soc = A->soc, *dwell_req = A->dwell_req;
    double *S = A->S, *V = A->V, *F = A->F, *T = A->T, *DW = A->DW;
    double *VS = A->VS, *FS = A->FS, *DTS = A->DTS, *SUMS = A->SUMS;
    int64_t *SI = A->SI, *LI = A->LI;
    int8_t *DEC = A->DEC;
    double *vs = VS + i * (k + 1), *fs = FS + i * (k + 1), *tdt = DTS + i * k;
    double *sums = SUMS + i * N_SUMS;
    double s = S[i], v = V[i], f = F[i], t = T[i];
    vs[0] = v;
    fs[0] = f;
    int active = mask[i] && !arrived[i];
    if (!active) {
        for (Py_ssize_t j = 0; j < k; j++) {
            vs[j + 1] = v;
            fs[j + 1] = f;
            tdt[j] = 0.0;
        }
        for (int m = 0; m < N_SUMS; m++)
            sums[m] = 0.0;
        return 0;
    }
    Py_ssize_t si = SI[i], li = LI[i], li0 = li;
    car_plan(self, v, f, u[i], rows + i * k * n_obs, gains + i * k, psi, plan);
    double dwell = DW[i], clk = clock[i], req = dwell_req[i];
    int dec = DEC[i], guard = guarded[i] != 0, is_arrived = 0;
    double red = 0.0, stop_runs = 0.0, speed_exc = 0.0;
    for (Py_ssize_t j = 0; j < k; j++) {
        if (!active) {
            vs[j + 1] = v;
            fs[j + 1] = f;
            tf[j] = tv[j] = tdt[j] = 0.0;
            continue;
        }
        double fg = grade_force(self, s);
        double f_hi = c[K_P_MAX] / (v > 1e-3 ? v : 1e-3);
        f_hi = c[K_F_ADH] < f_hi ? c[K_F_ADH] : f_hi;
        double f_cmd = plan[j];
        f_cmd = f_cmd < c[K_F_MIN] ? c[K_F_MIN] : (f_cmd > f_hi ? f_hi : f_cmd);
        /* stop guard (StopGuard.force_limits) */
        double t_sig = t + clk;
        double d_stop = self->stop_pos[si] - s - c[K_STANDOFF];
        int at_line = v < c[K_STOPPED] && d_stop < c[K_STOP_ZONE];
        dwell = at_line ? dwell + dt : 0.0;
        if (at_line && dwell >= req) {
            si += 1;
            dwell = 0.0;
            d_stop = self->stop_pos[si] - s - c[K_STANDOFF];
        }
        int phase = light_phase(self, li, t_sig);
        double d_light = self->light_pos[li] - s - c[K_STANDOFF];
        if (phase == 0 && dec == 1)
            dec = 0;
        if (phase == 1 && dec == 0)
            dec = v * v <= 2.0 * c[K_YTHR] * np_max(d_light, 0.1) ? 1 : 2;
        if (phase == 2 && dec == 0)
            dec = 1;
        if (li >= self->n_lights)
            dec = 0;
        double d = np_min(d_stop, dec == 1 ? d_light : inf);
        if (guard) {   /* StopGuard.force_limits: creep floor, then the envelope cap */
            double f_rl = v > 0.0 ? c[K_A_RL] + v * (c[K_B_RL] + c[K_C_RL] * v) : 0.0;
            if (v < c[K_CREEP_SPEED]) {
                double floor = c[K_M_EFF] * (c[K_K_ENV] * (c[K_CREEP_SPEED] - v)) + f_rl + fg;
                f_cmd = np_max(f_cmd, floor);
            }
            if (d < inf) {
                double v_allow = sqrt(2.0 * c[K_B_ENV] * np_max(d, 0.0));
                double acc = c[K_K_ENV] * (v_allow - v) - (d > 0.0 ? c[K_B_ENV] : 0.0);
                acc = np_max(acc, -c[K_EMERG]);
                double cap = c[K_M_EFF] * acc + f_rl + fg;
                if (!(v > 0.0) && cap < 0.0)
                    cap = 0.0;
                if (cap < f_cmd)
                    f_cmd = cap;
            }
        }
        double v_new = rk4_speed(c, v, f_cmd - fg);
        double s_new = s + half_dt * (v + v_new);
        /* lines crossed (StopGuard.passed) */
        if (s_new > self->stop_pos[si]) {
            si += 1;
            dwell = 0.0;
            stop_runs += 1.0;
        }
        if (s_new > self->light_pos[li]) {
            if (light_phase(self, li, t_sig + dt) == 2)
                red += 1.0;
            li += 1;
            dec = 0;
        }
        long idx = (long)s;
        idx = idx < 0 ? 0 : (idx < self->n_limits ? idx : (long)self->n_limits - 1);
        double vmid = 0.5 * (v + v_new);
        double excess = vmid - self->limits[idx] - c[K_TOL];
        if (excess > 0.0)
            speed_exc += excess * dt;
        tf[j] = f_cmd;
        tv[j] = vmid;
        tdt[j] = dt;
        s = s_new;
        v = v_new;
        f = f_cmd;
        t = t + dt;
        vs[j + 1] = v;
        fs[j + 1] = f;
        if (s_new >= c[K_LENGTH] || (s_new >= c[K_FINISH] && v_new < c[K_STOPPED])) {
            is_arrived = 1;
            active = 0;
        }
    }
    double u_oc = interp(soc[i], self->ocv_soc, self->ocv_v, self->n_ocv);
    car_energy(c, tf, tv, tdt, k, soc[i], u_oc, work, sums);
    for (Py_ssize_t j = 0; j < k; j++)  /* compliance: |v - v_adv| over the samples */
        gap[j] = fabs(vs[j + 1] - v_adv[i]) * tdt[j];
    sums[SUM_DT] = row_sum(tdt, k);
    sums[SUM_GAP] = row_sum(gap, k);
    sums[SUM_RED] = red;
    sums[SUM_STOP] = stop_runs;
    sums[SUM_SPEEDING] = speed_exc;
    S[i] = s;
    V[i] = v;
    F[i] = f;
    T[i] = t;
    SI[i] = si;
    LI[i] = li;
    DW[i] = dwell;
    DEC[i] = (int8_t)dec;
    if (is_arrived)
        arrived[i] = 1;
    return li != li0;
}

static PyObject *Road_step(RoadObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *names[N_BUFS] = {
        "mask", "u", "v_adv", "rows", "gains", "s", "v", "f", "t", "clock", "soc", "arrived",
        "stop_idx", "light_idx", "dwell", "dwell_req", "decision", "guarded", "vs", "fs",
        "dts", "sums"};
    static const char kinds[N_BUFS] = {'?', 'd', 'd', 'd', 'd', 'd', 'd', 'd', 'd', 'd', 'd', '?',
                                       'i', 'i', 'd', 'd', 'b', '?', 'd', 'd', 'd', 'd'};
    static const int writable[N_BUFS] = {0, 0, 0, 0, 0, 1, 1, 1, 1, 0, 0, 1, 1, 1, 1, 0, 1, 0, 1,
                                         1, 1, 1};
    if (nargs != N_BUFS) {
        PyErr_Format(PyExc_TypeError, "Road.step takes %d arrays (%zd given)", N_BUFS, nargs);
        return NULL;
    }
    Buf bufs[N_BUFS];
    memset(bufs, 0, sizeof(bufs));
    Py_ssize_t n = -1, k = self->k, n_obs = self->n_obs;
    for (int i = 0; i < N_BUFS; i++) {
        Py_ssize_t count = -1;
        if (n >= 0)
            count = i == B_ROWS ? n * k * n_obs : i == B_GAINS || i == B_DTS ? n * k
                  : i == B_VS || i == B_FS ? n * (k + 1) : i == B_SUMS ? n * N_SUMS : n;
        if (get_buf(args[i], &bufs[i], kinds[i], count, writable[i], names[i]) < 0) {
            release(bufs, N_BUFS);
            return NULL;
        }
        if (i == B_MASK)
            n = bufs[i].view.len;
    }
#define ARR(idx, type) ((type *)bufs[idx].view.buf)
    Arrays A = {
        .mask = ARR(B_MASK, char), .guarded = ARR(B_GUARDED, char),
        .arrived = ARR(B_ARRIVED, char), .u = ARR(B_U, double), .v_adv = ARR(B_VADV, double),
        .rows = ARR(B_ROWS, double), .gains = ARR(B_GAINS, double),
        .clock = ARR(B_CLOCK, double), .soc = ARR(B_SOC, double),
        .dwell_req = ARR(B_DWELL_REQ, double), .S = ARR(B_S, double), .V = ARR(B_V, double),
        .F = ARR(B_F, double), .T = ARR(B_T, double), .DW = ARR(B_DWELL, double),
        .VS = ARR(B_VS, double), .FS = ARR(B_FS, double), .DTS = ARR(B_DTS, double),
        .SUMS = ARR(B_SUMS, double), .SI = ARR(B_STOP, int64_t), .LI = ARR(B_LIGHT, int64_t),
        .DEC = ARR(B_DECISION, int8_t)};
    Py_ssize_t bad = -1;
    for (Py_ssize_t i = 0; i < n && bad < 0; i++)  /* the route tables end at a sentinel */
        if (A.mask[i] && !A.arrived[i] && (A.SI[i] < 0 || A.SI[i] > self->n_stops
                                          || A.LI[i] < 0 || A.LI[i] > self->n_lights))
            bad = i;
    if (bad >= 0) {
        PyErr_Format(PyExc_ValueError, "kernel: car %zd has stop_idx %zd / light_idx %zd "
                     "outside the route's %zd stops / %zd lights", bad, (Py_ssize_t)A.SI[bad],
                     (Py_ssize_t)A.LI[bad], self->n_stops, self->n_lights);
        release(bufs, N_BUFS);
        return NULL;
    }
    long crossed = 0;
    int no_memory = 0;
    const size_t scratch = (size_t)(8 * k + n_obs);
    /* cars are independent: split them over threads when there are enough of them */
#pragma omp parallel if (n >= PARALLEL_MIN_CARS) reduction(+ : crossed)
    {
        double *work = malloc(scratch * sizeof(double));
        if (work == NULL) {
#pragma omp atomic write
            no_memory = 1;
        }
#pragma omp for schedule(dynamic, PARALLEL_CHUNK_CARS)
        for (Py_ssize_t i = 0; i < n; i++)
            if (work != NULL)
                crossed += step_car(self, &A, i, work);
        free(work);
    }
#undef ARR
    release(bufs, N_BUFS);
    if (no_memory)
        return PyErr_NoMemory();
    return PyLong_FromLong(crossed);
}

static PyMethodDef Road_methods[] = {
    {"step", (PyCFunction)(void (*)(void))Road_step, METH_FASTCALL,
     "step(mask, u, v_adv, rows, gains, s, v, f, t, clock, soc, arrived, stop_idx, light_idx, dwell, "
     "dwell_req, decision, guarded, vs, fs, dts, sums) -> number of cars that passed a light\n\n"
     "Advance the cars in mask by one decision period in place (see koopenv/envs/kernel.py)."},
    {NULL, NULL, 0, NULL}};

static PyTypeObject RoadType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "koopenv.envs._kernel.Road",
    .tp_basicsize = sizeof(RoadObject),
    .tp_dealloc = (destructor)Road_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Route, vehicle and guard tables of one fleet, and its period step.",
    .tp_methods = Road_methods,
    .tp_init = (initproc)Road_init,
    .tp_new = PyType_GenericNew,
};

static PyObject *kernel_threads(PyObject *module, PyObject *unused)
{
    (void)module;
    (void)unused;
#ifdef _OPENMP
    return PyLong_FromLong(omp_get_max_threads());
#else
    return PyLong_FromLong(1);
#endif
}

static PyMethodDef kernel_functions[] = {
    {"threads", kernel_threads, METH_NOARGS,
     "threads() -> how many threads a large batch is split over (1 without OpenMP)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef kernel_module = {
    PyModuleDef_HEAD_INIT, "_kernel",
    "Compiled decision period of koopenv/SpeedAdvisory-v0 (see koopenv/envs/kernel.py).", -1,
    kernel_functions};

PyMODINIT_FUNC PyInit__kernel(void)
{
    if (PyType_Ready(&RoadType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&kernel_module);
    if (m == NULL)
        return NULL;
    PyObject *names = PyTuple_New(N_CONSTANTS);
    for (int i = 0; names != NULL && i < N_CONSTANTS; i++)
        PyTuple_SET_ITEM(names, i, PyUnicode_FromString(constant_names[i]));
    Py_INCREF(&RoadType);
    if (names == NULL || PyModule_AddObject(m, "CONSTANTS", names) < 0
        || PyModule_AddObject(m, "Road", (PyObject *)&RoadType) < 0
        || PyModule_AddIntConstant(m, "N_SUMS", N_SUMS) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
