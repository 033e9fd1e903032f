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
