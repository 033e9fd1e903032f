/* ehss-fmi test FMU kit: the model core shared by the FMI 2.0 and FMI 3.0 entry points.
 *
 * Written for this project (tests/cfmus/README.md). The model is table driven: the
 * generated header kit_model.h (written by tests/cfmus/kit.py next to this file at
 * build time) declares KIT_VARS (one entry per value reference, vr = index), the
 * number of storage slots, the start values (kit_starts) and KIT_OPS, the equations:
 *
 *   KIT_COPY      dst = a               (any kind, element-wise; continuous)
 *   KIT_ADD       dst = a + b           (float kinds; continuous)
 *   KIT_GAIN      dst = b * a           (float kinds, b a scalar parameter; continuous)
 *   KIT_INTEGRATE dst += h * a          (float kinds, at each doStep: explicit Euler,
 *                                        exact for a held over the step)
 *   KIT_LAG       dst += h * (a - dst) / b  (first order lag, b = time constant)
 *   KIT_COUNT     dst += 1              (integer kinds, at each doStep)
 *   KIT_VDP       Van der Pol oscillator, dst = x0, a = x1, b = mu, at each doStep
 *                 (explicit Euler from the old values):
 *                 x0 += h * x1, x1 += h * (mu * (1 - x0 * x0) * x1 - x0)
 *
 * "Continuous" equations are evaluated after every set, at exitInitializationMode and
 * after every doStep, so outputs are always consistent with inputs (direct feedthrough).
 */
#ifndef KIT_CORE_H
#define KIT_CORE_H

#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

enum { K_F64, K_F32, K_I8, K_U8, K_I16, K_U16, K_I32, K_U32, K_I64, K_U64, K_BOOL, K_STR, K_BIN, K_ENUM, K_CLOCK };
enum { S_NEVER = 0, S_ALWAYS = 1, S_BEFORE_INIT_END = 2, S_STRUCTURAL = 3 };
enum { KIT_COPY, KIT_ADD, KIT_GAIN, KIT_INTEGRATE, KIT_LAG, KIT_COUNT, KIT_VDP };
enum { ST_INSTANTIATED, ST_CONFIGURATION, ST_INITIALIZATION, ST_STEP, ST_EVENT, ST_TERMINATED };
enum { KIT_OK = 0, KIT_WARNING = 1, KIT_DISCARD = 2, KIT_ERROR = 3, KIT_FATAL = 4 };

typedef struct {
    int kind;
    int offset;      /* first storage slot */
    int fixed_size;  /* number of elements when size_vr < 0 (1 for scalars) */
    int size_vr;     /* vr of the structural parameter giving the size, or -1 */
    int max_size;    /* slots reserved */
    int settable;    /* S_* */
    const char *name;
} KitVar;

typedef struct { int op, dst, a, b; } KitOp;

typedef struct {
    union { double d; int64_t i; uint64_t u; } v;
    char *p;   /* string (NUL terminated) or binary data, owned */
    size_t n;  /* binary size */
} KitSlot;

static char *kit_memdup(const void *src, size_t n) {
    char *p = (char *)malloc(n + 1);
    if (!p) return NULL;
    if (n) memcpy(p, src, n);
    p[n] = '\0';
    return p;
}

#include "kit_model.h"

_Static_assert(sizeof(void *) * 8 <= 64, "callback buffer");
typedef struct KitInstance {
    KitSlot slots[KIT_NSLOTS];
    double time;
    double stop_time;  /* given to setupExperiment / enterInitializationMode */
    int stop_defined;
    int terminated;    /* the FMU asked to terminate (KIT_TERMINATE_AT) */
    double first_h;
    int64_t steps;
    int state;
    int logging_on;
    int event_mode_used;
    int early_return_allowed;
    int64_t calls; /* doStep calls */
    char *name;
    void *env;
    unsigned char cb[64]; /* the entry points' copy of the importer's callbacks */
    void (*log)(struct KitInstance *, int status, const char *category, const char *message);
} KitInstance;

static int kit_instances = 0; /* live instances in this process (this shared object) */

/* Faults (models with the parameters fault, fault_phase, ..., see kit.py faulty_plant):
 * kit_fault(c, phase, t) does what the parameter "fault" says when "fault_phase" is
 * this phase, and, in doStep, when t >= fault_time and the watched parameter equals
 * fault_value (fault_value = 0: any value). Real faults, no message: a store through
 * a NULL pointer (SIGSEGV), abort(), exit(fault_exit_status), a sleeping hang and a
 * busy hang. With $KIT_FAULT_MARKER set, the file it names is created first (so that a
 * test knows that the fault has begun, e.g. before it signals a hung process). */
enum { KF_NONE = 0, KF_SEGV = 1, KF_ABORT = 2, KF_EXIT = 3, KF_HANG = 4, KF_SPIN = 5 };
enum { KP_INSTANTIATE = 1, KP_INITIALIZE = 2, KP_DO_STEP = 3, KP_TERMINATE = 4, KP_FREE_INSTANCE = 5 };
static int *volatile kit_null = NULL;     /* opaque to the optimizer: the store really happens */
static volatile uint64_t kit_spin = 0;

static void kit_fault(const struct KitInstance *c, int phase, double t);

static void kit_log(KitInstance *c, int status, const char *category, const char *fmt, ...) {
    char buf[1024];
    va_list ap;
    if (!c || !c->log) return;
    if (status == KIT_OK && !c->logging_on) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    c->log(c, status, category, buf);
}

static int kit_fail(KitInstance *c, const char *fmt, ...) {
    char buf[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    if (c && c->log) c->log(c, KIT_ERROR, "logStatusError", buf);
    return KIT_ERROR;
}
#define KIT_FAIL kit_fail

static int kit_is_float(int kind) { return kind == K_F64 || kind == K_F32; }
static int kit_is_unsigned(int kind) { return kind == K_U8 || kind == K_U16 || kind == K_U32 || kind == K_U64; }

static size_t kit_size(const KitInstance *c, const KitVar *v) {
    if (v->size_vr < 0) return (size_t)v->fixed_size;
    return (size_t)c->slots[KIT_VARS[v->size_vr].offset].v.u;
}

static void kit_slot_copy(KitSlot *dst, const KitSlot *src, int kind) {
    if (kind == K_STR || kind == K_BIN) {
        if (dst == src) return;
        free(dst->p);
        dst->p = kit_memdup(src->p ? src->p : "", src->p ? (kind == K_STR ? strlen(src->p) : src->n) : 0);
        dst->n = src->n;
    } else {
        dst->v = src->v;
    }
}

static void kit_store_float(KitSlot *s, int kind, double x) { s->v.d = kind == K_F32 ? (double)(float)x : x; }

/* The continuous equations. */
static void kit_compute(KitInstance *c) {
    for (int k = 0; k < KIT_NOPS; k++) {
        const KitOp *op = &KIT_OPS[k];
        const KitVar *d = &KIT_VARS[op->dst], *a = &KIT_VARS[op->a];
        size_t n = kit_size(c, d), na = kit_size(c, a);
        if (na < n) n = na;
        KitSlot *ds = &c->slots[d->offset];
        const KitSlot *as = &c->slots[a->offset];
        switch (op->op) {
        case KIT_COPY:
            for (size_t j = 0; j < n; j++) kit_slot_copy(&ds[j], &as[j], d->kind);
            break;
        case KIT_ADD: {
            const KitSlot *bs = &c->slots[KIT_VARS[op->b].offset];
            for (size_t j = 0; j < n; j++) kit_store_float(&ds[j], d->kind, as[j].v.d + bs[j].v.d);
            break;
        }
        case KIT_GAIN: {
            double g = c->slots[KIT_VARS[op->b].offset].v.d;
            for (size_t j = 0; j < n; j++) kit_store_float(&ds[j], d->kind, g * as[j].v.d);
            break;
        }
        default:
            break;
        }
    }
}

/* The discrete-time equations of one step of size h. */
static void kit_advance(KitInstance *c, double h) {
    for (int k = 0; k < KIT_NOPS; k++) {
        const KitOp *op = &KIT_OPS[k];
        const KitVar *d = &KIT_VARS[op->dst], *a = &KIT_VARS[op->a];
        size_t n = kit_size(c, d);
        KitSlot *ds = &c->slots[d->offset];
        const KitSlot *as = &c->slots[a->offset];
        switch (op->op) {
        case KIT_INTEGRATE:
            for (size_t j = 0; j < n; j++) kit_store_float(&ds[j], d->kind, ds[j].v.d + h * as[j].v.d);
            break;
        case KIT_LAG: {
            double tau = c->slots[KIT_VARS[op->b].offset].v.d;
            for (size_t j = 0; j < n; j++) kit_store_float(&ds[j], d->kind, ds[j].v.d + h * (as[j].v.d - ds[j].v.d) / tau);
            break;
        }
        case KIT_VDP: {
            double mu = c->slots[KIT_VARS[op->b].offset].v.d;
            KitSlot *x1s = &c->slots[a->offset];
            double x0 = ds[0].v.d, x1 = x1s[0].v.d;
            double dx1 = mu * (1.0 - x0 * x0) * x1 - x0;
            ds[0].v.d = x0 + h * x1;
            x1s[0].v.d = x1 + h * dx1;
            break;
        }
        case KIT_COUNT:
            for (size_t j = 0; j < n; j++) {
                if (kit_is_unsigned(d->kind)) ds[j].v.u += 1; else ds[j].v.i += 1;
            }
            break;
        default:
            break;
        }
    }
}

static void kit_free_slots(KitSlot *slots) {
    for (int k = 0; k < KIT_NSLOTS; k++) { free(slots[k].p); slots[k].p = NULL; }
}

static void kit_reset_values(KitInstance *c) {
    kit_free_slots(c->slots);
    memset(c->slots, 0, sizeof c->slots);
    kit_starts(c->slots);
    c->time = 0.0;
    c->first_h = 0.0;
    c->steps = 0;
    c->terminated = 0;
    kit_compute(c);
}

static KitInstance *kit_new(const char *name, const char *token, void *env, const void *cb, size_t cb_size,
                            void (*log)(KitInstance *, int, const char *, const char *), int logging_on) {
    KitInstance tmp;
    memset(&tmp, 0, sizeof tmp);
    if (cb && cb_size <= sizeof tmp.cb) memcpy(tmp.cb, cb, cb_size);
    tmp.name = (char *)(name ? name : "?");
    tmp.env = env;
    tmp.log = log;
    if (!token || strcmp(token, KIT_GUID) != 0) {
        KIT_FAIL(&tmp, "%s: wrong GUID/instantiation token %s, expected %s", tmp.name, token ? token : "(null)", KIT_GUID);
        return NULL;
    }
    if (KIT_ONCE_PER_PROCESS && kit_instances > 0) {
        KIT_FAIL(&tmp, "%s: this FMU can be instantiated only once per process (canBeInstantiatedOnlyOncePerProcess)", tmp.name);
        return NULL;
    }
    KitInstance *c = (KitInstance *)calloc(1, sizeof *c);
    if (!c) return NULL;
    c->name = kit_memdup(tmp.name, strlen(tmp.name));
    c->env = env;
    memcpy(c->cb, tmp.cb, sizeof c->cb);
    c->log = log;
    c->logging_on = logging_on;
    c->state = ST_INSTANTIATED;
    kit_reset_values(c);
    kit_instances++;
    kit_fault(c, KP_INSTANTIATE, 0.0);
    return c;
}

static void kit_delete(KitInstance *c) {
    if (!c) return;
    kit_free_slots(c->slots);
    free(c->name);
    free(c);
    kit_instances--;
}

/* Can variable v be set now? */
static int kit_check_set(KitInstance *c, unsigned vr, int want_kind, int alt_kind, const char *fn) {
    if (vr >= KIT_NVARS) return KIT_FAIL(c, "%s: unknown value reference %u", fn, vr);
    const KitVar *v = &KIT_VARS[vr];
    if (v->kind != want_kind && v->kind != alt_kind) return KIT_FAIL(c, "%s: variable %s (vr %u) has another type", fn, v->name, vr);
    switch (v->settable) {
    case S_ALWAYS: return KIT_OK;
    case S_BEFORE_INIT_END:
        if (c->state <= ST_INITIALIZATION) return KIT_OK;
        return KIT_FAIL(c, "%s: %s is fixed and cannot be set after initialization", fn, v->name);
    case S_STRUCTURAL:
        if (c->state <= ST_CONFIGURATION) return KIT_OK;
        return KIT_FAIL(c, "%s: structural parameter %s can only be set in the instantiated state or configuration mode", fn, v->name);
    default:
        return KIT_FAIL(c, "%s: %s is not an input or a parameter", fn, v->name);
    }
}

static int kit_check_get(KitInstance *c, unsigned vr, int want_kind, int alt_kind, const char *fn) {
    if (vr >= KIT_NVARS) return KIT_FAIL(c, "%s: unknown value reference %u", fn, vr);
    const KitVar *v = &KIT_VARS[vr];
    if (v->kind != want_kind && v->kind != alt_kind) return KIT_FAIL(c, "%s: variable %s (vr %u) has another type", fn, v->name, vr);
    return KIT_OK;
}

static void kit_set_time(KitInstance *c, double t) {
    c->time = t;
    if (KIT_TIME_VR >= 0) c->slots[KIT_VARS[KIT_TIME_VR].offset].v.d = t;
}

/* One step; h must stay the first step size unless KIT_VARIABLE_STEP.
 * KIT_STRICT_STOP: t + h past the stopTime given at set-up (by as little as one ulp) is an
 * error, as 20-sim's FMUs refuse it. KIT_TERMINATE_AT > 0: the step that reaches that time
 * asks to terminate; with `partial` (FMI 2.0) it stops there and returns discard
 * (fmi2LastSuccessfulTime = KIT_TERMINATE_AT), else (FMI 3.0) it completes. */
static int kit_do_step(KitInstance *c, double t, double h, int partial) {
    if (c->state != ST_STEP) return KIT_FAIL(c, "doStep: not in step mode");
    if (!(h > 0.0)) return KIT_FAIL(c, "doStep: communication step size %g must be > 0", h);
    if (c->terminated) return KIT_FAIL(c, "doStep: the FMU asked to terminate at t=%.17g", c->time);
    if (KIT_STRICT_STOP && c->stop_defined && t + h > c->stop_time)
        return KIT_FAIL(c, "Exceeded model finish time: %.17g > %.17g", t + h, c->stop_time);
    if (fabs(t - c->time) > 1e-9 * (1.0 + fabs(t))) return KIT_FAIL(c, "doStep: currentCommunicationPoint %.17g, but the FMU is at %.17g", t, c->time);
    if (c->steps == 0) c->first_h = h;
    else if (!KIT_VARIABLE_STEP && fabs(h - c->first_h) > 1e-12 * c->first_h)
        return KIT_FAIL(c, "doStep: communication step size %.17g differs from the first %.17g; this FMU cannot handle a variable communication step size", h, c->first_h);
    if (KIT_DISCARD_AT > 0 && t <= KIT_DISCARD_AT && KIT_DISCARD_AT < t + h) { /* Capabilities.discard_at */
        kit_log(c, KIT_DISCARD, "logStatusDiscard", "doStep from t=%.17g over h=%.17g discarded: the state stays at t", t, h);
        return KIT_DISCARD;
    }
    if (KIT_TERMINATE_AT > 0 && t + h >= KIT_TERMINATE_AT) {
        c->terminated = 1;
        if (partial) {
            kit_advance(c, KIT_TERMINATE_AT - t);
            c->steps++;
            kit_set_time(c, KIT_TERMINATE_AT);
            kit_compute(c);
            kit_log(c, KIT_DISCARD, "logStatusDiscard", "end of the counter: terminating at t=%.17g", c->time);
            return KIT_DISCARD;
        }
        kit_log(c, KIT_OK, "logAll", "end of the counter: terminating at t=%.17g", t + h);
    }
    kit_advance(c, h);
    c->steps++;
    c->time = t + h;
    kit_set_time(c, c->time);
    kit_compute(c);
    for (int w = 0; w < KIT_NWARN; w++) { /* Capabilities.warn_at: the step is done, with a warning */
        if (t <= KIT_WARN_AT[w] && KIT_WARN_AT[w] < t + h) {
            kit_log(c, KIT_WARNING, "logStatusWarning", "warning %d at t=%.17g (step from t=%.17g)", w, KIT_WARN_AT[w], t);
            return KIT_WARNING;
        }
    }
    return KIT_OK;
}

typedef struct { KitSlot slots[KIT_NSLOTS]; double time, first_h; int64_t steps; int state; } KitState;

static int kit_get_state(KitInstance *c, void **out) {
    if (!KIT_GET_SET_STATE) return KIT_FAIL(c, "getFMUState: not supported (canGetAndSetFMUState = false)");
    KitState *s = *out ? (KitState *)*out : (KitState *)calloc(1, sizeof(KitState));
    if (!s) return KIT_FAIL(c, "getFMUState: out of memory");
    for (int vr = 0; vr < KIT_NVARS; vr++) {
        const KitVar *v = &KIT_VARS[vr];
        for (int j = 0; j < v->max_size; j++) kit_slot_copy(&s->slots[v->offset + j], &c->slots[v->offset + j], v->kind);
    }
    s->time = c->time; s->first_h = c->first_h; s->steps = c->steps; s->state = c->state;
    *out = s;
    return KIT_OK;
}

static int kit_set_state(KitInstance *c, void *in) {
    if (!KIT_GET_SET_STATE) return KIT_FAIL(c, "setFMUState: not supported (canGetAndSetFMUState = false)");
    KitState *s = (KitState *)in;
    if (!s) return KIT_FAIL(c, "setFMUState: null state");
    for (int vr = 0; vr < KIT_NVARS; vr++) {
        const KitVar *v = &KIT_VARS[vr];
        for (int j = 0; j < v->max_size; j++) kit_slot_copy(&c->slots[v->offset + j], &s->slots[v->offset + j], v->kind);
    }
    c->time = s->time; c->first_h = s->first_h; c->steps = s->steps; c->state = s->state;
    return KIT_OK;
}

static void kit_fault(const KitInstance *c, int phase, double t) {
#if KIT_FAULT_VR >= 0
    const KitSlot *s = c->slots;
    int64_t kind = s[KIT_VARS[KIT_FAULT_VR].offset].v.i;
    if (kind == KF_NONE || s[KIT_VARS[KIT_FAULT_PHASE_VR].offset].v.i != phase) return;
    if (phase == KP_DO_STEP && t < s[KIT_VARS[KIT_FAULT_TIME_VR].offset].v.d - 1e-9) return;
    double want = s[KIT_VARS[KIT_FAULT_VALUE_VR].offset].v.d;
    if (want != 0.0 && s[KIT_VARS[KIT_FAULT_WATCH_VR].offset].v.d != want) return;
    const char *marker = getenv("KIT_FAULT_MARKER"); /* tests wait for this file */
    if (marker && *marker) {
        FILE *f = fopen(marker, "w");
        if (f) fclose(f);
    }
    switch (kind) {
    case KF_SEGV: *kit_null = 1; break;
    case KF_ABORT: abort();
    case KF_EXIT: exit((int)s[KIT_VARS[KIT_FAULT_EXIT_VR].offset].v.i);
    case KF_HANG:
        for (;;) { struct timespec ts = {0, 50000000}; nanosleep(&ts, NULL); }
    case KF_SPIN:
        for (;;) kit_spin++;
    default: break;
    }
#else
    (void)c; (void)phase; (void)t;
#endif
}

static int kit_free_state(KitInstance *c, void **in) {
    if (!KIT_GET_SET_STATE) return KIT_FAIL(c, "freeFMUState: not supported (canGetAndSetFMUState = false)");
    if (in && *in) {
        kit_free_slots(((KitState *)*in)->slots);
        free(*in);
        *in = NULL;
    }
    return KIT_OK;
}

#endif
