/* ehss-fmi master kernel: CSV text of float64 columns, as Python's repr() writes them.
 *
 * Written for this project; built at run time by ehss_fmi/master/kernel.py with gcc (like
 * the native loader) and loaded with ctypes.PyDLL (the GIL stays held: the fallback calls
 * the interpreter). kernel.py generates ehss_kernel_scale.h next to the build: for every
 * binary exponent E of a normal double, k (a power of ten) and M = floor(T * 2^s) with
 * T = 2^(E - 1075) * 10^-k * 2^64, M in [2^127, 2^128).
 *
 * Shortest round trip (ehss_repr): v = m 2^e (m the 53-bit significand) is scaled to
 * V = v 10^-k in [1e16, 2e17), kept as a 128-bit fixed-point number with 64 fraction
 * bits, with the bounds L, H of the interval of reals that round to v (half an ulp either
 * side, a quarter below at a power of two). The result is the multiple of the largest
 * power of ten 10^j inside (L, H), the one nearest V: the shortest digits that read back
 * as v, the nearest of those; what Python's repr (dtoa mode 0) returns. The scaled
 * numbers are exact to within 2 units of 2^-64; whenever a decision is closer than
 * 8 units (a bound or a tie: rare), and for subnormals, the value goes through Python's
 * own PyOS_double_to_string(v, 'r', 0, Py_DTSF_ADD_DOT_0) instead, so the text is
 * repr(v) in every case. The layout is repr's: exponent form when the decimal point
 * position decpt (v = 0.d1d2... 10^decpt) is <= -4 or > 16, as "d.ddde-05".
 */
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

#include "ehss_kernel_scale.h" /* EHSS_SCALE[2047] = {hi, lo, k, s} */

typedef unsigned __int128 u128;

/* from the interpreter (ctypes.PyDLL: resolved in the running process) */
extern char *PyOS_double_to_string(double val, char format_code, int precision, int flags, int *type);
extern void PyMem_Free(void *p);
#define EHSS_DTSF_ADD_DOT_0 0x02

static const uint64_t POW10[19] = {
    1ull, 10ull, 100ull, 1000ull, 10000ull, 100000ull, 1000000ull, 10000000ull, 100000000ull,
    1000000000ull, 10000000000ull, 100000000000ull, 1000000000000ull, 10000000000000ull,
    100000000000000ull, 1000000000000000ull, 10000000000000000ull, 100000000000000000ull,
    1000000000000000000ull,
};

static long fallbacks = 0;

/* Number of values formatted by the interpreter since the library was loaded (tests). */
long ehss_repr_fallbacks(void) { return fallbacks; }

static u128 dist(u128 a, u128 b) { return a > b ? a - b : b - a; }

/* repr(v) without the interpreter into o; returns the end, or NULL when undecided. */
static char *fast_repr(double v, char *o)
{
    uint64_t bits;
    memcpy(&bits, &v, sizeof bits);
    int neg = (int)(bits >> 63), E = (int)((bits >> 52) & 0x7ff);
    uint64_t frac = bits & ((1ull << 52) - 1);
    if (E == 0x7ff) {
        if (frac) { memcpy(o, "nan", 3); return o + 3; }
        if (neg) *o++ = '-';
        memcpy(o, "inf", 3);
        return o + 3;
    }
    if (E == 0) {
        if (frac) return NULL; /* subnormal */
        if (neg) *o++ = '-';
        memcpy(o, "0.0", 3);
        return o + 3;
    }
    const uint64_t m = frac | (1ull << 52);
    const int sh = EHSS_SCALE[E].s;
    const u128 M = ((u128)EHSS_SCALE[E].hi << 64) | EHSS_SCALE[E].lo;
    const u128 V = (((u128)m * EHSS_SCALE[E].hi) << (64 - sh)) + (((u128)m * EHSS_SCALE[E].lo) >> sh);
    const u128 T = M >> sh; /* one ulp, in units of V */
    const u128 L = V - ((frac == 0 && E > 1) ? (T >> 2) : (T >> 1)), H = V + (T >> 1);
    const u128 EPS = 8;
    const uint64_t vi = (uint64_t)(V >> 64);
    uint64_t best = 0;
    int found = 0;
    for (int j = 0; j <= 17; j++) {
        uint64_t q = vi / POW10[j], c[2] = {q * POW10[j], (q + 1) * POW10[j]};
        int in[2];
        for (int i = 0; i < 2; i++) {
            u128 c64 = (u128)c[i] << 64;
            if (dist(c64, L) <= EPS || dist(c64, H) <= EPS) return NULL;
            in[i] = c64 > L && c64 < H;
        }
        if (!in[0] && !in[1]) break;
        if (in[0] && in[1]) {
            u128 d0 = dist(V, (u128)c[0] << 64), d1 = dist(V, (u128)c[1] << 64);
            if (dist(d0, d1) <= 2 * EPS) return NULL;
            best = d0 < d1 ? c[0] : c[1];
        } else {
            best = in[0] ? c[0] : c[1];
        }
        found = 1;
    }
    if (!found) return NULL;
    char digits[24];
    int n = 0;
    for (uint64_t x = best; x; x /= 10) digits[n++] = (char)('0' + x % 10);
    int decpt = n + EHSS_SCALE[E].k; /* v = 0.d1d2... 10^decpt */
    int first = 0;                   /* digits are reversed: strip trailing zeros */
    while (first < n - 1 && digits[first] == '0') first++;
    int len = n - first;
    char d[24];
    for (int i = 0; i < len; i++) d[i] = digits[n - 1 - i];
    if (neg) *o++ = '-';
    if (decpt <= -4 || decpt > 16) {
        int x = decpt - 1;
        *o++ = d[0];
        if (len > 1) {
            *o++ = '.';
            memcpy(o, d + 1, (size_t)(len - 1));
            o += len - 1;
        }
        *o++ = 'e';
        *o++ = x < 0 ? '-' : '+';
        if (x < 0) x = -x;
        if (x >= 100) *o++ = (char)('0' + x / 100);
        *o++ = (char)('0' + (x / 10) % 10);
        *o++ = (char)('0' + x % 10);
    } else if (decpt <= 0) {
        *o++ = '0';
        *o++ = '.';
        for (int i = 0; i < -decpt; i++) *o++ = '0';
        memcpy(o, d, (size_t)len);
        o += len;
    } else if (decpt < len) {
        memcpy(o, d, (size_t)decpt);
        o += decpt;
        *o++ = '.';
        memcpy(o, d + decpt, (size_t)(len - decpt));
        o += len - decpt;
    } else {
        memcpy(o, d, (size_t)len);
        o += len;
        for (int i = len; i < decpt; i++) *o++ = '0';
        *o++ = '.';
        *o++ = '0';
    }
    return o;
}

/* repr(v) into o (at most EHSS_REPR_MAX bytes); the end, or NULL if the interpreter failed. */
static char *ehss_repr(double v, char *o)
{
    char *end = fast_repr(v, o);
    if (end) return end;
    fallbacks++;
    char *text = PyOS_double_to_string(v, 'r', 0, EHSS_DTSF_ADD_DOT_0, NULL);
    if (!text) return NULL;
    size_t n = strlen(text);
    memcpy(o, text, n);
    PyMem_Free(text);
    return o + n;
}

/* CSV text of rows x ncols float64 values, column i at cols[i] (rows doubles each):
 * values separated by ',' and rows ended by '\n'. out needs rows * ncols * 25 bytes.
 * Returns the number of bytes written, or -1 (no memory in the interpreter). */
long ehss_format_rows(const double *const *cols, long ncols, long rows, char *out)
{
    char *o = out;
    for (long r = 0; r < rows; r++) {
        for (long i = 0; i < ncols; i++) {
            o = ehss_repr(cols[i][r], o);
            if (!o) return -1;
            *o++ = i + 1 < ncols ? ',' : '\n';
        }
    }
    return (long)(o - out);
}

/* ------------------------------------------------------------------ the fixed-step loop
 *
 * The Python loop (execution.py, _run_fixed) as data: the operations of every phase
 * (FMI calls with the arguments the Python closures pass, and element copies of the
 * feeds), run for the steps n_begin .. n_end - 1:
 *
 *   t = t0 + n h: the step operations of phase n mod L;
 *   m = n + 1, t = t0 + m h: the exchange of phase m mod L (the final one at m = total,
 *   at t = stop; the steps' last_from/stop give the last step, which ends on stop);
 *   the recorder's row when m mod every == 0 or m == last.
 *
 * It returns (res->steps: the next step to run, all before it complete) after a row that
 * fills the recorder's chunk, before a step whose calls might overflow the warning
 * buffer, and at the first call with a status above warning (res->status, res->op,
 * res->time; that step unfinished). Warnings (status 1) are collected for Python's
 * policy. Built with -ffp-contract=off: t0 + m h and scale * x + offset round as in Python.
 */

enum { EHSS_GET_SET2 = 0, EHSS_GET_SET3 = 1, EHSS_DO_STEP2 = 2, EHSS_COPY = 3, EHSS_AFFINE = 4, EHSS_DO_STEP3 = 5 };
#define EHSS_TERMINATE 100 /* res->status: fmi3DoStep set terminateSimulation */

typedef struct {
    int kind, size;
    void *function, *component;
    const unsigned int *refs;
    size_t n_refs;
    void *values;
    size_t n_values;
    double step, last_from, stop, origin, scale, offset; /* origin: NaN, or the grid's start */
    char *target;
    const char *source;
    int site; /* the breadcrumb of an FMI call (ehss_fmi.supervision.label) */
    void *flags[4]; /* fmi3DoStep: eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime */
} EhssOp;

typedef struct {
    double *time;           /* the time column of the chunk */
    long row, chunk, every, last;
    long n;                 /* columns besides time */
    char *const *column;    /* column[i] + row * size[i] <- source[i]; size -1: C int -> bool */
    const char *const *source;
    const long *size;
} EhssRecord;

typedef struct {
    long steps;
    int status, op;
    double time;
    long n_warnings, capacity; /* capacity >= the calls of any one step */
    int *warning_op;
    double *warning_time;
} EhssResult;

typedef int (*get_set2_fn)(void *, const unsigned int *, size_t, void *);
typedef int (*get_set3_fn)(void *, const unsigned int *, size_t, void *, size_t);
typedef int (*do_step2_fn)(void *, double, double, int);
typedef int (*do_step3_fn)(void *, double, double, bool, bool *, bool *, bool *, double *);

static double step_size(const EhssOp *op, double t)
{
    if (t < op->last_from) /* to the next grid point (fmi.grid_step), or a constant step */
        return op->origin == op->origin
            ? (op->origin + (double)(llround((t - op->origin) / op->step) + 1) * op->step) - t : op->step;
    double h = op->stop - t; /* the last step ends exactly on stop (fmi.final_step) */
    return t + h > op->stop ? nextafter(h, 0.0) : h;
}

/* The breadcrumb (ehss_fmi.supervision): before each FMI call its site, before each
 * doStep its time, into memory a supervising process reads if the FMU kills this one. */
static int *ehss_crumb_call;
static double *ehss_crumb_time;

void ehss_breadcrumb(int *call, double *time)
{
    ehss_crumb_call = call;
    ehss_crumb_time = time;
}

/* 0: done; -1: a call failed (res->status, res->op, res->time) */
static int run_ops(const EhssOp *ops, int lo, int hi, double t, EhssResult *res)
{
    for (int i = lo; i < hi; i++) {
        const EhssOp *op = &ops[i];
        int status = 0;
        if ((op->kind <= EHSS_DO_STEP2 || op->kind == EHSS_DO_STEP3) && ehss_crumb_call) {
            if (op->kind == EHSS_DO_STEP2 || op->kind == EHSS_DO_STEP3) *ehss_crumb_time = t;
            *ehss_crumb_call = op->site;
        }
        switch (op->kind) {
        case EHSS_GET_SET2:
            status = ((get_set2_fn)op->function)(op->component, op->refs, op->n_refs, op->values);
            break;
        case EHSS_GET_SET3:
            status = ((get_set3_fn)op->function)(op->component, op->refs, op->n_refs, op->values, op->n_values);
            break;
        case EHSS_DO_STEP2:
            status = ((do_step2_fn)op->function)(op->component, t, step_size(op, t), 1);
            break;
        case EHSS_DO_STEP3:
            status = ((do_step3_fn)op->function)(op->component, t, step_size(op, t), true, op->flags[0],
                                                 op->flags[1], op->flags[2], op->flags[3]);
            break;
        case EHSS_COPY:
            memcpy(op->target, op->source, (size_t)op->size);
            break;
        case EHSS_AFFINE: {
            double x;
            memcpy(&x, op->source, sizeof x);
            x = op->scale * x + op->offset;
            memcpy(op->target, &x, sizeof x);
            break;
        }
        default:
            break;
        }
        if (status) {
            if (status > 1) {
                res->status = status;
                res->op = i;
                res->time = t;
                return -1;
            }
            res->warning_op[res->n_warnings] = i;
            res->warning_time[res->n_warnings] = t;
            res->n_warnings++;
        }
        if (op->kind == EHSS_DO_STEP3 && *(bool *)op->flags[1]) { /* the FMU ends the run */
            res->status = EHSS_TERMINATE;
            res->op = i;
            res->time = t;
            return -1;
        }
    }
    return 0;
}

void ehss_run(const EhssOp *ops, const int *step_offsets, const int *exchange_offsets, int phases,
              int final_lo, int final_hi, long total, double t0, double h, double stop, long n_begin,
              long n_end, EhssRecord *rec, EhssResult *res)
{
    res->status = 0;
    res->n_warnings = 0;
    long n = n_begin;
    while (n < n_end) {
        int p = (int)(n % phases);
        long m = n + 1;
        int q = (int)(m % phases);
        int lo = m < total ? exchange_offsets[q] : final_lo, hi = m < total ? exchange_offsets[q + 1] : final_hi;
        long calls = (step_offsets[p + 1] - step_offsets[p]) + (hi - lo);
        if (res->n_warnings + calls > res->capacity) break;
        if (run_ops(ops, step_offsets[p], step_offsets[p + 1], t0 + (double)n * h, res) < 0) break;
        double t = m < total ? t0 + (double)m * h : stop; /* the last point is stop itself */
        if (run_ops(ops, lo, hi, t, res) < 0) break;
        n = m;
        if (rec && (m % rec->every == 0 || m == rec->last)) {
            long r = rec->row;
            rec->time[r] = t;
            for (long i = 0; i < rec->n; i++) {
                long size = rec->size[i];
                if (size > 0) {
                    memcpy(rec->column[i] + r * size, rec->source[i], (size_t)size);
                } else { /* an FMI 2.0 Boolean (a C int) into a bool column */
                    int b;
                    memcpy(&b, rec->source[i], sizeof b);
                    rec->column[i][r] = (char)(b != 0);
                }
            }
            rec->row = r + 1;
            if (rec->row == rec->chunk) break;
        }
    }
    res->steps = n;
}
