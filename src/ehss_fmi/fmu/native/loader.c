/*
 * ehss-fmi native loader for PythonFMU co-simulation FMUs (FMI 2.0, Linux).
 *
 * PythonFMU's binary (libpythonfmu-export.so) is not linked against libpython:
 * it expects the process that loads it to already provide the Python C API
 * symbols.  That holds inside a Python host (FMPy), but a native C/C++ host
 * fails to load it ("undefined symbol: _Py_NoneStruct") or crashes.
 *
 * This small library is placed in the FMU as binaries/linux64/<id>.so, with the
 * original PythonFMU library renamed to binaries/linux64/<id>_pythonfmu.so.
 * It exports the fmi2 co-simulation API.  On the first fmi2Instantiate it
 *
 *   1. checks whether the process already provides Python's symbols
 *      (dlsym(RTLD_DEFAULT, "Py_IsInitialized")): a Python host such as FMPy.
 *      Then nothing is loaded and the FMU runs in the host's interpreter;
 *   2. otherwise looks for a libpython that is already mapped into the process
 *      but was loaded with RTLD_LOCAL, and promotes it to RTLD_GLOBAL (so that
 *      a process never ends up with two interpreters);
 *   3. otherwise dlopens a libpython with RTLD_GLOBAL, trying in order:
 *      $EHSS_FMI_LIBPYTHON (explicit override; failure is an error),
 *      the absolute path recorded at build time, the build version's sonames,
 *      and finally other CPython 3 versions' sonames (with a warning);
 *      before Python is initialised it calls Py_SetProgramName() with the
 *      matching python executable so that the interpreter finds its own
 *      standard library instead of whatever "python3" is first on $PATH;
 *   4. dlopens the real PythonFMU library next to itself (found via dladdr)
 *      and forwards every fmi2 call to it through function pointers.
 *
 * The component pointer returned by the real library is handed to the host
 * unchanged, so forwarding adds no state.  All configuration is baked in at
 * compile time with -D macros (see ehss_fmi.fmu.native.loader).
 *
 * Set EHSS_FMI_LOADER_DEBUG=1 to trace the search on stderr.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <link.h>
#include <pthread.h>
#include <signal.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <wchar.h>

/* ---- build-time configuration ------------------------------------------ */
#ifndef EHSS_PY_MAJOR
#define EHSS_PY_MAJOR 3
#endif
#ifndef EHSS_PY_MINOR
#error "EHSS_PY_MINOR must be defined (minor version of the build Python)"
#endif
#ifndef EHSS_LIBPYTHON_PATH /* absolute path of the build machine's libpython, "" if none */
#define EHSS_LIBPYTHON_PATH ""
#endif
#ifndef EHSS_PYTHON_EXECUTABLE /* the matching python executable, "" if unknown */
#define EHSS_PYTHON_EXECUTABLE ""
#endif
#ifndef EHSS_REAL_SUFFIX
#define EHSS_REAL_SUFFIX "_pythonfmu.so"
#endif
#ifndef EHSS_TABLE_SUFFIX /* the variable table written by install_native_loader */
#define EHSS_TABLE_SUFFIX "_variables.txt"
#endif
#ifndef EHSS_OTHER_MINORS_MAX /* newest CPython 3 minor version tried as last resort */
#define EHSS_OTHER_MINORS_MAX 19
#endif
#ifndef EHSS_OTHER_MINORS_MIN
#define EHSS_OTHER_MINORS_MIN 8
#endif

#define EHSS_EXPORT __attribute__((visibility("default")))

/* ---- the FMI 2.0 types we need (ABI of fmi2TypesPlatform.h "default") --- */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String,
                                   fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

/* ---- forwarded functions: X(name, return type, error value, params, args) */
#define EHSS_FMI2_FUNCTIONS(X)                                                                   \
    X(fmi2SetDebugLogging, fmi2Status, fmi2Error,                                               \
      (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]), (c, on, n, cats))   \
    X(fmi2SetupExperiment, fmi2Status, fmi2Error,                                               \
      (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0, fmi2Boolean stopDef,     \
       fmi2Real t1),                                                                            \
      (c, tolDef, tol, t0, stopDef, t1))                                                        \
    X(fmi2EnterInitializationMode, fmi2Status, fmi2Error, (fmi2Component c), (c))               \
    X(fmi2ExitInitializationMode, fmi2Status, fmi2Error, (fmi2Component c), (c))                \
    X(fmi2Terminate, fmi2Status, fmi2Error, (fmi2Component c), (c))                             \
    X(fmi2Reset, fmi2Status, fmi2Error, (fmi2Component c), (c))                                 \
    X(fmi2GetReal, fmi2Status, fmi2Error,                                                       \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (c, vr, n, v))  \
    X(fmi2GetInteger, fmi2Status, fmi2Error,                                                    \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]),              \
      (c, vr, n, v))                                                                            \
    X(fmi2GetBoolean, fmi2Status, fmi2Error,                                                    \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]),              \
      (c, vr, n, v))                                                                            \
    X(fmi2GetString, fmi2Status, fmi2Error,                                                     \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (c, vr, n, v)) \
    X(fmi2SetReal, fmi2Status, fmi2Error,                                                       \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),           \
      (c, vr, n, v))                                                                            \
    X(fmi2SetInteger, fmi2Status, fmi2Error,                                                    \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),        \
      (c, vr, n, v))                                                                            \
    X(fmi2SetBoolean, fmi2Status, fmi2Error,                                                    \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),        \
      (c, vr, n, v))                                                                            \
    X(fmi2SetString, fmi2Status, fmi2Error,                                                     \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),         \
      (c, vr, n, v))                                                                            \
    X(fmi2GetFMUstate, fmi2Status, fmi2Error, (fmi2Component c, fmi2FMUstate * s), (c, s))      \
    X(fmi2SetFMUstate, fmi2Status, fmi2Error, (fmi2Component c, fmi2FMUstate s), (c, s))        \
    X(fmi2FreeFMUstate, fmi2Status, fmi2Error, (fmi2Component c, fmi2FMUstate * s), (c, s))     \
    X(fmi2SerializedFMUstateSize, fmi2Status, fmi2Error,                                        \
      (fmi2Component c, fmi2FMUstate s, size_t * n), (c, s, n))                                 \
    X(fmi2SerializeFMUstate, fmi2Status, fmi2Error,                                             \
      (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n), (c, s, b, n))                  \
    X(fmi2DeSerializeFMUstate, fmi2Status, fmi2Error,                                           \
      (fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate * s), (c, b, n, s))          \
    X(fmi2GetDirectionalDerivative, fmi2Status, fmi2Error,                                      \
      (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[],  \
       size_t nz, const fmi2Real dv[], fmi2Real dz[]),                                          \
      (c, u, nu, z, nz, dv, dz))                                                                \
    X(fmi2SetRealInputDerivatives, fmi2Status, fmi2Error,                                       \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],         \
       const fmi2Real v[]),                                                                     \
      (c, vr, n, o, v))                                                                         \
    X(fmi2GetRealOutputDerivatives, fmi2Status, fmi2Error,                                      \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],         \
       fmi2Real v[]),                                                                           \
      (c, vr, n, o, v))                                                                         \
    X(fmi2DoStep, fmi2Status, fmi2Error,                                                        \
      (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior), (c, t, h, noSetPrior)) \
    X(fmi2CancelStep, fmi2Status, fmi2Error, (fmi2Component c), (c))                            \
    X(fmi2GetStatus, fmi2Status, fmi2Error,                                                     \
      (fmi2Component c, const fmi2StatusKind k, fmi2Status * v), (c, k, v))                     \
    X(fmi2GetRealStatus, fmi2Status, fmi2Error,                                                 \
      (fmi2Component c, const fmi2StatusKind k, fmi2Real * v), (c, k, v))                       \
    X(fmi2GetIntegerStatus, fmi2Status, fmi2Error,                                              \
      (fmi2Component c, const fmi2StatusKind k, fmi2Integer * v), (c, k, v))                    \
    X(fmi2GetBooleanStatus, fmi2Status, fmi2Error,                                              \
      (fmi2Component c, const fmi2StatusKind k, fmi2Boolean * v), (c, k, v))                    \
    X(fmi2GetStringStatus, fmi2Status, fmi2Error,                                               \
      (fmi2Component c, const fmi2StatusKind k, fmi2String * v), (c, k, v))

typedef fmi2Component (*ehss_instantiate_fn)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                             const fmi2CallbackFunctions *, fmi2Boolean,
                                             fmi2Boolean);
typedef void (*ehss_free_instance_fn)(fmi2Component);

static struct {
    ehss_instantiate_fn fmi2Instantiate;
    ehss_free_instance_fn fmi2FreeInstance;
#define EHSS_MEMBER(name, ret, err, params, args) ret(*name) params;
    EHSS_FMI2_FUNCTIONS(EHSS_MEMBER)
#undef EHSS_MEMBER
} real;

/* ---- state --------------------------------------------------------------- */
static pthread_mutex_t ehss_lock = PTHREAD_MUTEX_INITIALIZER;
static int ehss_state;          /* 0 = not tried, 1 = ready, -1 = failed */
static void *ehss_real_handle;  /* the PythonFMU library */
static char ehss_error[8192];   /* why loading failed */
static char ehss_notes[2 * PATH_MAX + 256]; /* how Python was found (debug log) */
static char ehss_warning[2048]; /* version mismatch etc. */
static wchar_t *ehss_program_name; /* must outlive the interpreter: never freed */

static int ehss_debug_enabled(void)
{
    const char *v = getenv("EHSS_FMI_LOADER_DEBUG");
    return v != NULL && v[0] != '\0' && strcmp(v, "0") != 0;
}

static void ehss_trace(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void ehss_trace(const char *fmt, ...)
{
    va_list ap;
    if (!ehss_debug_enabled()) return;
    fputs("ehss-fmi loader: ", stderr);
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static void ehss_append(char *buf, size_t size, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static void ehss_append(char *buf, size_t size, const char *fmt, ...)
{
    size_t used = strlen(buf);
    va_list ap;
    if (used + 1 >= size) return;
    va_start(ap, fmt);
    vsnprintf(buf + used, size - used, fmt, ap);
    va_end(ap);
}

/* ---- finding Python ------------------------------------------------------ */
static int ehss_process_has_python(void)
{
    (void)dlerror();
    return dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL;
}

struct ehss_phdr_search {
    char path[PATH_MAX];
};

static int ehss_find_mapped_libpython(struct dl_phdr_info *info, size_t size, void *data)
{
    struct ehss_phdr_search *s = data;
    const char *name = info->dlpi_name;
    const char *base;
    (void)size;
    if (name == NULL || name[0] == '\0') return 0;
    base = strrchr(name, '/');
    base = base ? base + 1 : name;
    if (strncmp(base, "libpython3", 10) == 0 && strstr(base, ".so") != NULL &&
        strcmp(base, "libpython3.so") != 0) {
        snprintf(s->path, sizeof s->path, "%s", name);
        return 1;
    }
    return 0;
}

/* dlopen a libpython candidate with RTLD_GLOBAL; append dlerror() to ehss_error. */
static void *ehss_try_libpython(const char *candidate, const char *why)
{
    void *h;
    if (candidate == NULL || candidate[0] == '\0') return NULL;
    h = dlopen(candidate, RTLD_NOW | RTLD_GLOBAL);
    if (h != NULL) {
        ehss_trace("loaded %s (%s)", candidate, why);
        ehss_append(ehss_notes, sizeof ehss_notes, "loaded %s (%s) with RTLD_GLOBAL", candidate,
                    why);
        return h;
    }
    {
        const char *e = dlerror();
        ehss_trace("cannot load %s (%s): %s", candidate, why, e ? e : "unknown error");
        ehss_append(ehss_error, sizeof ehss_error, "\n  %s (%s): %s", candidate, why,
                    e ? e : "unknown error");
    }
    return NULL;
}

static void *ehss_load_libpython(void)
{
    char soname[64];
    void *h;
    const char *override = getenv("EHSS_FMI_LIBPYTHON");

    if (override != NULL && override[0] != '\0') {
        h = ehss_try_libpython(override, "$EHSS_FMI_LIBPYTHON");
        if (h == NULL)
            ehss_append(ehss_error, sizeof ehss_error,
                        "\n  $EHSS_FMI_LIBPYTHON is set, so no other libpython was tried");
        return h;
    }
    if (EHSS_LIBPYTHON_PATH[0] != '\0' && access(EHSS_LIBPYTHON_PATH, R_OK) == 0) {
        h = ehss_try_libpython(EHSS_LIBPYTHON_PATH, "path recorded when the FMU was built");
        if (h) return h;
    } else if (EHSS_LIBPYTHON_PATH[0] != '\0') {
        ehss_append(ehss_error, sizeof ehss_error, "\n  %s (path recorded at build time): missing",
                    EHSS_LIBPYTHON_PATH);
    }
    snprintf(soname, sizeof soname, "libpython%d.%d.so.1.0", EHSS_PY_MAJOR, EHSS_PY_MINOR);
    if ((h = ehss_try_libpython(soname, "soname of the build Python version"))) return h;
    snprintf(soname, sizeof soname, "libpython%d.%d.so", EHSS_PY_MAJOR, EHSS_PY_MINOR);
    if ((h = ehss_try_libpython(soname, "development symlink of the build Python version")))
        return h;
    for (int minor = EHSS_OTHER_MINORS_MAX; minor >= EHSS_OTHER_MINORS_MIN; --minor) {
        if (minor == EHSS_PY_MINOR) continue;
        snprintf(soname, sizeof soname, "libpython3.%d.so.1.0", minor);
        h = dlopen(soname, RTLD_NOW | RTLD_GLOBAL);
        if (h != NULL) {
            ehss_trace("loaded %s (other Python version)", soname);
            ehss_append(ehss_notes, sizeof ehss_notes,
                        "loaded %s with RTLD_GLOBAL (no Python %d.%d found)", soname,
                        EHSS_PY_MAJOR, EHSS_PY_MINOR);
            return h;
        }
    }
    ehss_append(ehss_error, sizeof ehss_error,
                "\n  libpython3.%d..3.%d.so.1.0 (other versions): none found",
                EHSS_OTHER_MINORS_MIN, EHSS_OTHER_MINORS_MAX);
    return NULL;
}

/* Version "X.Y" of the Python now in the process (Py_GetVersion), 0 on failure. */
static int ehss_running_version(int *major, int *minor)
{
    const char *(*get_version)(void) = (const char *(*)(void))dlsym(RTLD_DEFAULT, "Py_GetVersion");
    if (get_version == NULL) return 0;
    return sscanf(get_version(), "%d.%d", major, minor) == 2;
}

static int ehss_is_file(const char *p)
{
    return p != NULL && p[0] != '\0' && access(p, X_OK) == 0;
}

/*
 * Pick the executable that the interpreter should consider itself to be, so that
 * Python's path configuration finds the standard library that belongs to the
 * libpython we loaded (by default CPython searches "python3" on $PATH, which may
 * be a venv or another installation).  Result written to out; "" if none.
 */
static void ehss_pick_program(void *libpython, int major, int minor, char *out, size_t size)
{
    char lib_real[PATH_MAX];
    char rec_real[PATH_MAX];
    char dir[PATH_MAX];
    struct link_map *lm = NULL;
    out[0] = '\0';
    if (dlinfo(libpython, RTLD_DI_LINKMAP, &lm) != 0 || lm == NULL || lm->l_name == NULL ||
        realpath(lm->l_name, lib_real) == NULL)
        return;
    /* 1. the executable recorded at build time, if this is the recorded libpython */
    if (EHSS_LIBPYTHON_PATH[0] != '\0' && realpath(EHSS_LIBPYTHON_PATH, rec_real) != NULL &&
        strcmp(rec_real, lib_real) == 0 && ehss_is_file(EHSS_PYTHON_EXECUTABLE)) {
        snprintf(out, size, "%s", EHSS_PYTHON_EXECUTABLE);
        return;
    }
    /* 2. <ancestor of the library's folder>/bin/pythonX.Y */
    snprintf(dir, sizeof dir, "%s", lib_real);
    for (;;) {
        char *slash = strrchr(dir, '/');
        char cand[PATH_MAX];
        int n;
        if (slash == NULL) break;
        *slash = '\0';
        n = snprintf(cand, sizeof cand, "%s/bin/python%d.%d", dir, major, minor);
        if (n > 0 && (size_t)n < sizeof cand && (size_t)n < size && ehss_is_file(cand)) {
            memcpy(out, cand, (size_t)n + 1);
            return;
        }
        if (dir[0] == '\0') break;
    }
    /* 3. the library itself: CPython then searches the stdlib upwards from its folder */
    snprintf(out, size, "%s", lib_real);
}

static void ehss_configure_interpreter(void *libpython)
{
    int (*is_initialized)(void) = (int (*)(void))dlsym(libpython, "Py_IsInitialized");
    void (*set_program_name)(const wchar_t *) =
        (void (*)(const wchar_t *))dlsym(libpython, "Py_SetProgramName");
    wchar_t *(*decode_locale)(const char *, size_t *) =
        (wchar_t * (*)(const char *, size_t *)) dlsym(libpython, "Py_DecodeLocale");
    char program[PATH_MAX];
    int major = 0, minor = 0;

    if (is_initialized == NULL || is_initialized()) return;
    if (!ehss_running_version(&major, &minor)) {
        major = EHSS_PY_MAJOR;
        minor = EHSS_PY_MINOR;
    }
    if (set_program_name == NULL || decode_locale == NULL) {
        ehss_trace("Py_SetProgramName not available; Python derives its home itself");
        return;
    }
    ehss_pick_program(libpython, major, minor, program, sizeof program);
    if (program[0] == '\0') return;
    ehss_program_name = decode_locale(program, NULL);
    if (ehss_program_name == NULL) return;
    set_program_name(ehss_program_name);
    ehss_trace("program name for the interpreter: %s", program);
    ehss_append(ehss_notes, sizeof ehss_notes, "; interpreter program name %s", program);
}

/* ---- loading the real library --------------------------------------------- */
/* ---- the model's variables (binaries/linux64/<id>_variables.txt) -------------
 *
 * Written by ehss_fmi.fmu.native.install_native_loader from modelDescription.xml:
 *   guid <guid>
 *   model <modelName>
 *   var <vr> <R|I|B|S> <causality> <variability> <name>
 * Without the file the loader checks no value references (and says so at debug level).
 */
enum { EHSS_C_PARAMETER, EHSS_C_CALCULATED, EHSS_C_INPUT, EHSS_C_OUTPUT, EHSS_C_LOCAL,
       EHSS_C_INDEPENDENT };
enum { EHSS_V_CONSTANT, EHSS_V_FIXED, EHSS_V_TUNABLE, EHSS_V_DISCRETE, EHSS_V_CONTINUOUS };
static const char *const ehss_causality_names[] = {"parameter", "calculatedParameter", "input",
                                                   "output",    "local",               "independent"};
static const char *const ehss_variability_names[] = {"constant", "fixed", "tunable", "discrete",
                                                     "continuous"};
typedef struct {
    fmi2ValueReference vr;
    char type; /* R, I, B, S */
    unsigned char causality, variability;
    char name[128];
} ehss_var;

static ehss_var *ehss_vars;
static size_t ehss_nvars;
static int ehss_have_table;
static char ehss_guid[128];
static char ehss_model[128];

static int ehss_lookup_name(const char *const *names, int n, const char *word)
{
    for (int i = 0; i < n; ++i)
        if (strcmp(names[i], word) == 0) return i;
    return -1;
}

static int ehss_var_cmp(const void *a, const void *b)
{
    const ehss_var *x = a, *y = b;
    if (x->type != y->type) return x->type < y->type ? -1 : 1;
    return x->vr < y->vr ? -1 : (x->vr > y->vr ? 1 : 0);
}

static const ehss_var *ehss_find_var(char type, fmi2ValueReference vr)
{
    ehss_var key;
    key.type = type;
    key.vr = vr;
    return bsearch(&key, ehss_vars, ehss_nvars, sizeof key, ehss_var_cmp);
}

static const ehss_var *ehss_find_any_type(fmi2ValueReference vr)
{
    static const char types[] = "RIBS";
    for (int i = 0; i < 4; ++i) {
        const ehss_var *v = ehss_find_var(types[i], vr);
        if (v) return v;
    }
    return NULL;
}

static void ehss_load_table(const char *path)
{
    FILE *f = fopen(path, "r");
    char line[512];
    size_t cap = 0;
    if (f == NULL) {
        ehss_trace("no variable table %s: value references are not checked", path);
        return;
    }
    while (fgets(line, sizeof line, f) != NULL) {
        unsigned vr;
        char type, caus[32], var[32], name[128];
        if (strncmp(line, "guid ", 5) == 0) {
            sscanf(line + 5, "%127s", ehss_guid);
        } else if (strncmp(line, "model ", 6) == 0) {
            sscanf(line + 6, "%127s", ehss_model);
        } else if (sscanf(line, "var %u %c %31s %31s %127s", &vr, &type, caus, var, name) == 5) {
            int c = ehss_lookup_name(ehss_causality_names, 6, caus);
            int v = ehss_lookup_name(ehss_variability_names, 5, var);
            if (c < 0 || v < 0 || strchr("RIBS", type) == NULL) continue;
            if (ehss_nvars == cap) {
                size_t ncap = cap ? 2 * cap : 64;
                ehss_var *p = realloc(ehss_vars, ncap * sizeof *p);
                if (p == NULL) break;
                ehss_vars = p;
                cap = ncap;
            }
            ehss_vars[ehss_nvars].vr = vr;
            ehss_vars[ehss_nvars].type = type;
            ehss_vars[ehss_nvars].causality = (unsigned char)c;
            ehss_vars[ehss_nvars].variability = (unsigned char)v;
            snprintf(ehss_vars[ehss_nvars].name, sizeof ehss_vars[ehss_nvars].name, "%s", name);
            ++ehss_nvars;
        }
    }
    fclose(f);
    qsort(ehss_vars, ehss_nvars, sizeof *ehss_vars, ehss_var_cmp);
    ehss_have_table = 1;
    ehss_trace("%zu variables read from %s", ehss_nvars, path);
}

/* <path of this library minus ".so"><suffix>, e.g. the renamed PythonFMU library. */
static int ehss_sibling_path(const char *suffix, char *out, size_t size)
{
    Dl_info info;
    char self[PATH_MAX];
    size_t n;
    if (dladdr((void *)&ehss_sibling_path, &info) == 0 || info.dli_fname == NULL) {
        snprintf(ehss_error, sizeof ehss_error, "dladdr() cannot locate the loader library");
        return 0;
    }
    if (realpath(info.dli_fname, self) == NULL) snprintf(self, sizeof self, "%s", info.dli_fname);
    n = strlen(self);
    if (n > 3 && strcmp(self + n - 3, ".so") == 0) self[n - 3] = '\0';
    if ((size_t)snprintf(out, size, "%s%s", self, suffix) >= size) {
        snprintf(ehss_error, sizeof ehss_error, "path of the loader library is too long");
        return 0;
    }
    return 1;
}

static void ehss_load_table(const char *path);
static int ehss_python_is_ours; /* 1: the loader loaded libpython (a native host) */
static void (*ehss_real_finalize)(void);
static void (*ehss_py_set_interrupt)(void);
static void *ehss_py_none;

static void ehss_at_exit(void)
{
    if (ehss_real_handle != NULL && ehss_real_finalize != NULL) ehss_real_finalize();
}

static int ehss_load_locked(void)
{
    char real_path[PATH_MAX + 64];
    int major, minor;

    char table_path[PATH_MAX + 64];

    ehss_error[0] = ehss_notes[0] = ehss_warning[0] = '\0';
    if (!ehss_sibling_path(EHSS_REAL_SUFFIX, real_path, sizeof real_path)) return 0;
    if (!ehss_sibling_path(EHSS_TABLE_SUFFIX, table_path, sizeof table_path)) return 0;
    if (!ehss_have_table) ehss_load_table(table_path);

    if (ehss_process_has_python()) {
        ehss_trace("the process already provides Python; using it");
        snprintf(ehss_notes, sizeof ehss_notes, "the host process already provides Python");
    } else {
        struct ehss_phdr_search s = {{0}};
        void *lib = NULL;
        if (dl_iterate_phdr(ehss_find_mapped_libpython, &s) != 0 && s.path[0] != '\0') {
            lib = dlopen(s.path, RTLD_NOW | RTLD_NOLOAD | RTLD_GLOBAL);
            if (lib != NULL) {
                ehss_trace("promoted already mapped %s to RTLD_GLOBAL", s.path);
                snprintf(ehss_notes, sizeof ehss_notes,
                         "promoted the already loaded %s to RTLD_GLOBAL", s.path);
            }
        }
        if (lib == NULL) {
            snprintf(ehss_error, sizeof ehss_error,
                     "no Python in this process and no usable libpython found for Python %d.%d. "
                     "Tried:",
                     EHSS_PY_MAJOR, EHSS_PY_MINOR);
            lib = ehss_load_libpython();
            if (lib == NULL) {
                ehss_append(ehss_error, sizeof ehss_error,
                            "\nInstall the shared CPython %d.%d runtime (Debian/Ubuntu: apt-get "
                            "install libpython%d.%d) or set EHSS_FMI_LIBPYTHON to the path of a "
                            "libpython%d.%d.so.1.0.",
                            EHSS_PY_MAJOR, EHSS_PY_MINOR, EHSS_PY_MAJOR, EHSS_PY_MINOR,
                            EHSS_PY_MAJOR, EHSS_PY_MINOR);
                return 0;
            }
            ehss_error[0] = '\0';
        }
        ehss_configure_interpreter(lib);
        ehss_python_is_ours = 1;
        /* the libpython handle is deliberately never closed: the interpreter must
           stay mapped for as long as the process may still use it */
    }
    if (ehss_running_version(&major, &minor) &&
        (major != EHSS_PY_MAJOR || minor != EHSS_PY_MINOR)) {
        snprintf(ehss_warning, sizeof ehss_warning,
                 "this FMU was built with Python %d.%d but runs in Python %d.%d", EHSS_PY_MAJOR,
                 EHSS_PY_MINOR, major, minor);
    }

    ehss_real_handle = dlopen(real_path, RTLD_NOW | RTLD_LOCAL);
    if (ehss_real_handle == NULL) {
        const char *e = dlerror();
        snprintf(ehss_error, sizeof ehss_error, "cannot load the PythonFMU library %s: %s",
                 real_path, e ? e : "unknown error");
        return 0;
    }
#define EHSS_LOOKUP(name)                                                                    \
    do {                                                                                     \
        *(void **)(&real.name) = dlsym(ehss_real_handle, #name);                             \
        if (real.name == NULL) {                                                             \
            snprintf(ehss_error, sizeof ehss_error, "%s does not export %s", real_path, #name); \
            return 0;                                                                        \
        }                                                                                    \
    } while (0)
    EHSS_LOOKUP(fmi2Instantiate);
    EHSS_LOOKUP(fmi2FreeInstance);
#define EHSS_LOOKUP_X(name, ret, err, params, args) EHSS_LOOKUP(name);
    EHSS_FMI2_FUNCTIONS(EHSS_LOOKUP_X)
#undef EHSS_LOOKUP_X
#undef EHSS_LOOKUP
    /* PythonFMU's library keeps its Python state in a static std::shared_ptr<PyState>
       whose C++ destructor runs among the exit handlers, and a destructor function
       (finalizePythonInterpreter, "pyState = nullptr") that runs later, in _dl_fini, on
       the destroyed shared_ptr: a write into freed memory that aborts the process at exit
       ("corrupted double-linked list") once enough such libraries are loaded. Exit
       handlers run last-registered first, so this one, registered after the library's
       own, resets pyState before its destructor runs; both later steps are then no-ops.
       (On dlclose of this loader glibc runs the handler too, which is as harmless.) */
    *(void **)(&ehss_real_finalize) = dlsym(ehss_real_handle, "finalizePythonInterpreter");
    if (ehss_real_finalize != NULL) atexit(ehss_at_exit);
    /* Once loaded, stay loaded (and so does PythonFMU's library): a host that unloads
       and reloads the FMU per instance (FMPy's freeInstance does) would otherwise pay
       about 10 kB of RSS per cycle, and a native host's interpreter would be finalized
       and initialized again each time. */
    {
        Dl_info self;
        if (dladdr((void *)&ehss_at_exit, &self) != 0 && self.dli_fname != NULL)
            (void)dlopen(self.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
    }
    /* the Python runtime's pieces the loader uses itself (libpython is global by now) */
    *(void **)(&ehss_py_set_interrupt) = dlsym(RTLD_DEFAULT, "PyErr_SetInterrupt");
    ehss_py_none = dlsym(RTLD_DEFAULT, "_Py_NoneStruct");
    return 1;
}

static int ehss_ensure_loaded(void)
{
    int ok;
    pthread_mutex_lock(&ehss_lock);
    if (ehss_state == 0) {
        ehss_state = ehss_load_locked() ? 1 : -1;
        if (ehss_state < 0) {
            ehss_trace("%s", ehss_error);
            if (ehss_real_handle != NULL) {
                dlclose(ehss_real_handle);
                ehss_real_handle = NULL;
            }
            memset(&real, 0, sizeof real);
        }
    }
    ok = ehss_state == 1;
    pthread_mutex_unlock(&ehss_lock);
    return ok;
}

__attribute__((destructor)) static void ehss_unload(void)
{
    if (ehss_real_handle != NULL) {
        dlclose(ehss_real_handle);
        ehss_real_handle = NULL;
    }
}

/* ---- instances, FMU states and the FMI state machine ----------------------- */
enum { EHSS_INSTANTIATED, EHSS_INIT_MODE, EHSS_STEP_COMPLETE, EHSS_TERMINATED, EHSS_ERROR,
       EHSS_FATAL };
static const char *const ehss_mode_names[] = {"instantiated", "initializationMode", "stepComplete",
                                              "terminated",   "error",              "fatal"};
#define M(x) (1u << (x))
#define EHSS_ANY_BUT_FATAL \
    (M(EHSS_INSTANTIATED) | M(EHSS_INIT_MODE) | M(EHSS_STEP_COMPLETE) | M(EHSS_TERMINATED) | M(EHSS_ERROR))
#define EHSS_INSTANCE_MAGIC 0x45485353u /* "EHSS" */
#define EHSS_STATE_MAGIC 0x53544154u    /* "STAT" */
#define EHSS_SERIAL_MAGIC "EHSSFMU\x01"
#define EHSS_SERIAL_HEADER 9 /* 8 bytes magic, 1 byte mode */

struct ehss_fmustate;
/* The fast path's bound Python methods of one instance (see "the fast path" below). */
#define EHSS_VR_CACHE 4
typedef struct {
    size_t n;
    fmi2ValueReference *vr; /* a copy of the value references */
    void *args;             /* the Python tuple ((vr0, vr1, ...),) */
} ehss_vr_args;
typedef struct {
    void *get_real, *set_real, *do_step; /* bound methods of the slave (strong references) */
    ehss_vr_args get_args[EHSS_VR_CACHE], set_args[EHSS_VR_CACHE];
    unsigned next_get, next_set;         /* round-robin replacement in the caches */
} ehss_fast;

typedef struct ehss_instance {
    unsigned magic;
    fmi2Component real;
    char name[256];
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    int logging_on;
    int mode;
    double last_successful_time; /* fmi2GetRealStatus(fmi2LastSuccessfulTime) */
    int wants_to_terminate;      /* fmi2GetBooleanStatus(fmi2Terminated) */
    ehss_fast fast;
    struct ehss_instance *next;
} ehss_instance;

typedef struct ehss_fmustate {
    unsigned magic;
    ehss_instance *owner;
    void *real; /* PythonFMU's state (a Python object) */
    int mode;   /* the instance's mode when the state was taken */
    struct ehss_fmustate *next;
} ehss_fmustate;

static pthread_mutex_t ehss_registry_lock = PTHREAD_MUTEX_INITIALIZER;
static ehss_instance *ehss_instances;
static ehss_fmustate *ehss_states;

/* One forwarded call in progress on this thread (what the Python side reports into). */
typedef struct {
    ehss_instance *inst;
    const char *function;
    int status;
    int interrupt;
} ehss_call;
static __thread ehss_call *ehss_current;


static const char *ehss_category(fmi2Status s)
{
    switch (s) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* Log through the host's logger. Warnings and worse always (as the Reference FMUs do);
   fmi2OK messages only with logging on. */
static void ehss_log(ehss_instance *inst, fmi2Status s, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static void ehss_log_message(ehss_instance *inst, fmi2Status s, const char *msg)
{
    ehss_trace("%s", msg);
    if (inst == NULL || inst->logger == NULL) return;
    if (s == fmi2OK && !inst->logging_on) return;
    inst->logger(inst->env, inst->name, s, ehss_category(s), "%s", msg);
}

static void ehss_log(ehss_instance *inst, fmi2Status s, const char *fmt, ...)
{
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    ehss_log_message(inst, s, msg);
}

static const char *ehss_model_name(void) { return ehss_model[0] ? ehss_model : "FMU"; }

/* The instance behind c, or NULL (c NULL, freed or not from this FMU). */
static ehss_instance *ehss_instance_of(fmi2Component c, const char *function)
{
    ehss_instance *p;
    if (c == NULL) {
        ehss_trace("%s: fmi2Component is NULL", function);
        return NULL;
    }
    pthread_mutex_lock(&ehss_registry_lock);
    for (p = ehss_instances; p != NULL && (void *)p != c; p = p->next) {
    }
    pthread_mutex_unlock(&ehss_registry_lock);
    if (p == NULL) ehss_trace("%s: %p is not a live instance of this FMU", function, c);
    return p;
}

/* The live FMU state s (of any instance of this FMU), or NULL. */
static ehss_fmustate *ehss_state_of(void *s)
{
    ehss_fmustate *p;
    pthread_mutex_lock(&ehss_registry_lock);
    for (p = ehss_states; p != NULL && (void *)p != s; p = p->next) {
    }
    pthread_mutex_unlock(&ehss_registry_lock);
    return p;
}

static void ehss_unlink_state(ehss_fmustate *s)
{
    ehss_fmustate **pp;
    pthread_mutex_lock(&ehss_registry_lock);
    for (pp = &ehss_states; *pp != NULL; pp = &(*pp)->next)
        if (*pp == s) {
            *pp = s->next;
            break;
        }
    pthread_mutex_unlock(&ehss_registry_lock);
}

/* Check that `function` may be called in the instance's current mode. */
static fmi2Status ehss_allowed(ehss_instance *inst, const char *function, unsigned allowed)
{
    if (inst->mode == EHSS_FATAL) {
        ehss_log(inst, fmi2Fatal, "%s: the instance was corrupted by an earlier fatal error; only "
                 "fmi2FreeInstance is possible", function);
        return fmi2Fatal;
    }
    if (allowed & M(inst->mode)) return fmi2OK;
    {
        char list[256] = "";
        for (int m = 0; m <= EHSS_ERROR; ++m)
            if (allowed & M(m))
                ehss_append(list, sizeof list, "%s%s", list[0] ? ", " : "", ehss_mode_names[m]);
        ehss_log(inst, fmi2Error, "%s called in state %s; allowed in: %s (FMI 2.0 state machine)",
                 function, ehss_mode_names[inst->mode], list);
    }
    return fmi2Error;
}

#define EHSS_BEGIN(fn, allowed)                                                   \
    ehss_instance *inst = ehss_instance_of(c, fn);                                \
    if (inst == NULL) return fmi2Error;                                           \
    {                                                                             \
        fmi2Status a_ = ehss_allowed(inst, fn, allowed);                          \
        if (a_ != fmi2OK) return a_;                                              \
    }                                                                             \
    if (real.fmi2Instantiate == NULL) return fmi2Error

/* Run a call into PythonFMU with the call record set, then merge what the Python side
   reported (ehss_loader_report) into the status, and re-deliver a deferred SIGINT. */
#define EHSS_FORWARD_CALL(inst_, fn, status_var, expr)                               \
    do {                                                                             \
        ehss_call call_ = {(inst_), (fn), 0, 0};                                     \
        ehss_call *saved_ = ehss_current;                                            \
        ehss_current = &call_;                                                       \
        status_var = (expr);                                                         \
        ehss_current = saved_;                                                       \
        status_var = ehss_merge((inst_), (fn), status_var, &call_);                  \
        if (call_.interrupt) ehss_pending_interrupt = 1;                             \
    } while (0)

static __thread int ehss_pending_interrupt;

static fmi2Status ehss_merge(ehss_instance *inst, const char *fn, fmi2Status st, ehss_call *call)
{
    if (st == fmi2Fatal) {
        /* a Python exception escaped the FMU's runtime: PythonFMU has released the
           instance's Python objects, so nothing but freeing (leaking) it is safe */
        inst->mode = EHSS_FATAL;
        ehss_log(inst, fmi2Fatal, "%s: the Python side of %s failed (see the messages above); "
                 "the instance is unusable", fn, ehss_model_name());
        return fmi2Fatal;
    }
    if (st == fmi2Pending) return st;
    if (call->status > (int)st) st = (fmi2Status)call->status;
    if (st == fmi2Error) inst->mode = EHSS_ERROR;
    return st;
}

/* The host sees a SIGINT that arrived during the call only now, in its own code. */
static void ehss_deliver_interrupt(void)
{
    if (ehss_pending_interrupt) {
        ehss_pending_interrupt = 0;
        if (ehss_py_set_interrupt != NULL) ehss_py_set_interrupt();
    }
}

#define EHSS_RETURN(st)            \
    do {                           \
        fmi2Status r_ = (st);      \
        ehss_deliver_interrupt();  \
        return r_;                 \
    } while (0)

/* ---- the side channel of the FMU's Python runtime (fmu/runtime.py) ----------- */

/* The status the current call returns is at least `status`; `message` (may be NULL) is
   logged at once through the host's logger. Ignored outside a forwarded call. */
EHSS_EXPORT void ehss_loader_report(int status, const char *message)
{
    ehss_call *call = ehss_current;
    if (call == NULL) return;
    if (status < fmi2OK) status = fmi2OK;
    if (status > fmi2Error) status = fmi2Error; /* fatal is for a corrupted instance only */
    if (status > call->status) call->status = status;
    if (message != NULL && message[0] != '\0') ehss_log(call->inst, (fmi2Status)status, "%s", message);
}

/* Log `message` with `status` through the host's logger without changing the status of
   the current call (what PythonFMU's log queue does; fmi2OK messages only with logging
   on). Ignored outside a forwarded call. */
EHSS_EXPORT void ehss_loader_log(int status, const char *message)
{
    ehss_call *call = ehss_current;
    if (call == NULL || message == NULL || message[0] == '\0') return;
    if (status < fmi2OK || status > fmi2Fatal) status = fmi2Error;
    ehss_log_message(call->inst, (fmi2Status)status, message);
}

/* A SIGINT arrived while the FMU's Python code ran: re-deliver it after the call. */
EHSS_EXPORT void ehss_loader_request_interrupt(void)
{
    if (ehss_current != NULL) ehss_current->interrupt = 1;
}

/* 1 inside a forwarded call on this thread (the runtime checks that it found the right library). */
EHSS_EXPORT int ehss_loader_in_call(void) { return ehss_current != NULL; }

/* ---- the fast path ------------------------------------------------------------
 *
 * PythonFMU's binary turns every fmi2GetReal/fmi2SetReal/fmi2DoStep into a
 * PyObject_CallMethod with a format string, builds the argument lists value by value
 * with Py_BuildValue and scans the slave's log queue afterwards: about 1.5 us per call,
 * more than the FMU's own Python code for a small model. When the FMU's runtime binds
 * them (ehss_loader_bind, from the slave's constructor), the loader calls the slave's
 * bound get_real/set_real/do_step itself, with the value-reference tuples cached per
 * instance. The methods are the same ones PythonFMU would call (wrapped by the runtime's
 * entry-point guard), so statuses, messages and interrupts are the same; the runtime logs
 * through the loader (ehss_loader_log), not PythonFMU's queue. Everything else goes
 * through PythonFMU. EHSS_FMI_LOADER_FAST=0 turns the fast path off.
 *
 * Only functions of CPython's stable ABI are used, looked up in the process when the
 * first instance binds (Python is loaded by then). PyObject pointers are opaque here.
 */
typedef void *ehss_py_object;
static struct {
    int ready; /* 0 = not looked up, 1 = ready, -1 = unavailable */
    int (*gil_ensure)(void);
    void (*gil_release)(int);
    ehss_py_object (*tuple_new)(ptrdiff_t);
    int (*tuple_set_item)(ehss_py_object, ptrdiff_t, ehss_py_object);
    ehss_py_object (*tuple_get_item)(ehss_py_object, ptrdiff_t);
    ehss_py_object (*long_from_unsigned_long)(unsigned long);
    ehss_py_object (*float_from_double)(double);
    double (*float_as_double)(ehss_py_object);
    ehss_py_object (*call_object)(ehss_py_object, ehss_py_object);
    ptrdiff_t (*list_size)(ehss_py_object);
    ehss_py_object (*list_get_item)(ehss_py_object, ptrdiff_t);
    int (*is_true)(ehss_py_object);
    ehss_py_object (*err_occurred)(void);
    void (*err_clear)(void);
    void (*incref)(ehss_py_object);
    void (*decref)(ehss_py_object);
} ehss_py;

static int ehss_fast_symbols(void)
{
    if (ehss_py.ready != 0) return ehss_py.ready > 0;
    {
        const char *off = getenv("EHSS_FMI_LOADER_FAST");
        if (off != NULL && strcmp(off, "0") == 0) {
            ehss_trace("fast path off (EHSS_FMI_LOADER_FAST=0)");
            ehss_py.ready = -1;
            return 0;
        }
    }
#define EHSS_PY_SYMBOL(field, name)                                        \
    do {                                                                   \
        *(void **)(&ehss_py.field) = dlsym(RTLD_DEFAULT, name);            \
        if (ehss_py.field == NULL) {                                       \
            ehss_trace("fast path off: %s not found", name);               \
            ehss_py.ready = -1;                                            \
            return 0;                                                      \
        }                                                                  \
    } while (0)
    EHSS_PY_SYMBOL(gil_ensure, "PyGILState_Ensure");
    EHSS_PY_SYMBOL(gil_release, "PyGILState_Release");
    EHSS_PY_SYMBOL(tuple_new, "PyTuple_New");
    EHSS_PY_SYMBOL(tuple_set_item, "PyTuple_SetItem");
    EHSS_PY_SYMBOL(tuple_get_item, "PyTuple_GetItem");
    EHSS_PY_SYMBOL(long_from_unsigned_long, "PyLong_FromUnsignedLong");
    EHSS_PY_SYMBOL(float_from_double, "PyFloat_FromDouble");
    EHSS_PY_SYMBOL(float_as_double, "PyFloat_AsDouble");
    EHSS_PY_SYMBOL(call_object, "PyObject_CallObject");
    EHSS_PY_SYMBOL(list_size, "PyList_Size");
    EHSS_PY_SYMBOL(list_get_item, "PyList_GetItem");
    EHSS_PY_SYMBOL(is_true, "PyObject_IsTrue");
    EHSS_PY_SYMBOL(err_occurred, "PyErr_Occurred");
    EHSS_PY_SYMBOL(err_clear, "PyErr_Clear");
    EHSS_PY_SYMBOL(incref, "Py_IncRef");
    EHSS_PY_SYMBOL(decref, "Py_DecRef");
#undef EHSS_PY_SYMBOL
    ehss_py.ready = 1;
    return 1;
}

static void ehss_fast_clear_cache(ehss_vr_args *cache)
{
    for (int i = 0; i < EHSS_VR_CACHE; ++i) {
        if (cache[i].args != NULL) ehss_py.decref(cache[i].args);
        free(cache[i].vr);
        memset(&cache[i], 0, sizeof cache[i]);
    }
}

/* Drop the bound methods and cached tuples; the caller holds the GIL. */
static void ehss_fast_drop_locked(ehss_instance *inst)
{
    ehss_fast *f = &inst->fast;
    void *methods[3] = {f->get_real, f->set_real, f->do_step};
    if (f->get_real == NULL && f->set_real == NULL && f->do_step == NULL) return;
    ehss_fast_clear_cache(f->get_args);
    ehss_fast_clear_cache(f->set_args);
    memset(f, 0, sizeof *f);
    for (int i = 0; i < 3; ++i)
        if (methods[i] != NULL) ehss_py.decref(methods[i]);
}

/* Drop them from C code that does not hold the GIL (free, reset). */
static void ehss_fast_drop(ehss_instance *inst)
{
    int gil;
    if (inst->fast.get_real == NULL && inst->fast.set_real == NULL && inst->fast.do_step == NULL)
        return;
    gil = ehss_py.gil_ensure();
    ehss_fast_drop_locked(inst);
    ehss_py.gil_release(gil);
}

/* Called by the FMU's runtime through ctypes.PYFUNCTYPE (so with the GIL held) from the
   slave's constructor, i.e. inside fmi2Instantiate or fmi2Reset: the bound methods the
   fast path calls for the instance being created. 1 if bound, 0 if not (no call in
   progress, fast path off or unavailable). */
EHSS_EXPORT int ehss_loader_bind(void *get_real, void *set_real, void *do_step)
{
    ehss_call *call = ehss_current;
    ehss_instance *inst;
    if (call == NULL || call->inst == NULL || get_real == NULL || set_real == NULL ||
        do_step == NULL || !ehss_fast_symbols())
        return 0;
    inst = call->inst;
    ehss_py.incref(get_real);
    ehss_py.incref(set_real);
    ehss_py.incref(do_step);
    ehss_fast_drop_locked(inst);
    inst->fast.get_real = get_real;
    inst->fast.set_real = set_real;
    inst->fast.do_step = do_step;
    ehss_trace("fast path bound for instance %s", inst->name);
    return 1;
}

/* The call's status is at least `status` and an error is logged: the Python side raised
   past the runtime's guard (a bug), or returned something unusable. */
static fmi2Status ehss_fast_failed(ehss_instance *inst, const char *fn, const char *what)
{
    if (ehss_py.err_occurred() != NULL) ehss_py.err_clear();
    ehss_log(inst, fmi2Error, "%s: internal error in %s's Python code: %s", fn, ehss_model_name(),
             what);
    return fmi2Error;
}

/* ((vr0, ..., vr_n-1),): from the cache, or made and cached (a new reference either way);
   NULL with a Python error set on failure. The caller holds the GIL. */
static void *ehss_fast_vr_args(ehss_vr_args *cache, unsigned *next, const fmi2ValueReference vr[],
                               size_t n)
{
    ehss_vr_args *slot;
    void *vrs, *args;
    for (int i = 0; i < EHSS_VR_CACHE; ++i)
        if (cache[i].args != NULL && cache[i].n == n &&
            memcmp(cache[i].vr, vr, n * sizeof vr[0]) == 0) {
            ehss_py.incref(cache[i].args);
            return cache[i].args;
        }
    vrs = ehss_py.tuple_new((ptrdiff_t)n);
    if (vrs == NULL) return NULL;
    for (size_t i = 0; i < n; ++i) {
        void *item = ehss_py.long_from_unsigned_long(vr[i]);
        if (item == NULL || ehss_py.tuple_set_item(vrs, (ptrdiff_t)i, item) != 0) {
            ehss_py.decref(vrs);
            return NULL;
        }
    }
    args = ehss_py.tuple_new(1);
    if (args == NULL || ehss_py.tuple_set_item(args, 0, vrs) != 0) { /* steals vrs */
        if (args == NULL) ehss_py.decref(vrs);
        else ehss_py.decref(args);
        return NULL;
    }
    slot = &cache[*next % EHSS_VR_CACHE];
    *next += 1;
    if (slot->args != NULL) ehss_py.decref(slot->args);
    free(slot->vr);
    slot->vr = malloc(n * sizeof vr[0] + 1);
    if (slot->vr == NULL) {
        slot->args = NULL;
        slot->n = 0;
        return args; /* works, just not cached */
    }
    memcpy(slot->vr, vr, n * sizeof vr[0]);
    slot->n = n;
    slot->args = args;
    ehss_py.incref(args);
    return args;
}

static fmi2Status ehss_fast_get_real(ehss_instance *inst, const fmi2ValueReference vr[], size_t n,
                                     fmi2Real v[])
{
    static const char fn[] = "fmi2GetReal";
    fmi2Status st = fmi2OK;
    int gil = ehss_py.gil_ensure();
    void *args = ehss_fast_vr_args(inst->fast.get_args, &inst->fast.next_get, vr, n);
    void *result = args != NULL ? ehss_py.call_object(inst->fast.get_real, args) : NULL;
    if (args != NULL) ehss_py.decref(args);
    if (result == NULL) {
        st = ehss_fast_failed(inst, fn, "get_real raised");
    } else if (ehss_py.list_size(result) != (ptrdiff_t)n) {
        st = ehss_fast_failed(inst, fn, "get_real did not return a list of nvr values");
    } else {
        for (size_t i = 0; i < n; ++i) {
            double x = ehss_py.float_as_double(ehss_py.list_get_item(result, (ptrdiff_t)i));
            if (x == -1.0 && ehss_py.err_occurred() != NULL) {
                st = ehss_fast_failed(inst, fn, "get_real returned a value that is not a number");
                break;
            }
            v[i] = x;
        }
    }
    if (result != NULL) ehss_py.decref(result);
    ehss_py.gil_release(gil);
    return st;
}

static fmi2Status ehss_fast_set_real(ehss_instance *inst, const fmi2ValueReference vr[], size_t n,
                                     const fmi2Real v[])
{
    static const char fn[] = "fmi2SetReal";
    fmi2Status st = fmi2OK;
    int gil = ehss_py.gil_ensure();
    void *vr_args = ehss_fast_vr_args(inst->fast.set_args, &inst->fast.next_set, vr, n);
    void *vrs = vr_args != NULL ? ehss_py.tuple_get_item(vr_args, 0) : NULL; /* borrowed */
    void *values = vrs != NULL ? ehss_py.tuple_new((ptrdiff_t)n) : NULL;
    void *args = NULL, *result = NULL;
    for (size_t i = 0; values != NULL && i < n; ++i) {
        void *item = ehss_py.float_from_double(v[i]);
        if (item == NULL || ehss_py.tuple_set_item(values, (ptrdiff_t)i, item) != 0) {
            ehss_py.decref(values);
            values = NULL;
        }
    }
    if (values != NULL) {
        args = ehss_py.tuple_new(2);
        if (args != NULL) { /* args = (vrs, values); SetItem steals both references */
            ehss_py.incref(vrs);
            ehss_py.tuple_set_item(args, 0, vrs);
            ehss_py.tuple_set_item(args, 1, values);
        } else {
            ehss_py.decref(values);
        }
    }
    if (args != NULL) {
        result = ehss_py.call_object(inst->fast.set_real, args);
        ehss_py.decref(args);
    }
    if (result == NULL) st = ehss_fast_failed(inst, fn, "set_real raised");
    else ehss_py.decref(result);
    if (vr_args != NULL) ehss_py.decref(vr_args);
    ehss_py.gil_release(gil);
    return st;
}

static fmi2Status ehss_fast_do_step(ehss_instance *inst, fmi2Real t, fmi2Real h)
{
    static const char fn[] = "fmi2DoStep";
    fmi2Status st;
    int gil = ehss_py.gil_ensure(), ok = -1;
    void *args = ehss_py.tuple_new(2), *result = NULL;
    if (args != NULL) {
        void *pt = ehss_py.float_from_double(t), *ph = ehss_py.float_from_double(h);
        if (pt != NULL) ehss_py.tuple_set_item(args, 0, pt);
        if (ph != NULL) ehss_py.tuple_set_item(args, 1, ph);
        if (pt != NULL && ph != NULL) result = ehss_py.call_object(inst->fast.do_step, args);
        ehss_py.decref(args);
    }
    if (result != NULL) {
        ok = ehss_py.is_true(result);
        ehss_py.decref(result);
    }
    /* PythonFMU: True -> fmi2OK, False -> fmi2Discard */
    st = ok < 0 ? ehss_fast_failed(inst, fn, "do_step raised") : ok ? fmi2OK : fmi2Discard;
    ehss_py.gil_release(gil);
    return st;
}

/* ---- argument checks ------------------------------------------------------- */
static const char *ehss_type_name(char t)
{
    switch (t) {
    case 'R': return "Real";
    case 'I': return "Integer";
    case 'B': return "Boolean";
    default: return "String";
    }
}

static fmi2Status ehss_check_array(ehss_instance *inst, const char *fn, const void *vr, size_t nvr,
                                   const void *values)
{
    if (nvr == 0) return fmi2OK;
    if (nvr > (size_t)INT_MAX) {
        ehss_log(inst, fmi2Error, "%s: nvr = %zu is not a valid number of variables", fn, nvr);
        return fmi2Error;
    }
    if (vr == NULL || values == NULL) {
        ehss_log(inst, fmi2Error, "%s: nvr = %zu but the %s array is NULL", fn, nvr,
                 vr == NULL ? "value reference" : "value");
        return fmi2Error;
    }
    return fmi2OK;
}

/* Every vr must name a variable of `type`; for a set also one that may be set now. */
static fmi2Status ehss_check_vrs(ehss_instance *inst, const char *fn, char type,
                                 const fmi2ValueReference vr[], size_t nvr, const void *values,
                                 int set)
{
    fmi2Status st = ehss_check_array(inst, fn, vr, nvr, values);
    if (st != fmi2OK || !ehss_have_table) return st;
    for (size_t i = 0; i < nvr; ++i) {
        const ehss_var *v = ehss_find_var(type, vr[i]);
        if (v == NULL) {
            const ehss_var *other = ehss_find_any_type(vr[i]);
            if (other != NULL)
                ehss_log(inst, fmi2Error, "%s: value reference %u (vr[%zu]) is the %s variable %s, "
                         "not a%s %s", fn, vr[i], i, ehss_type_name(other->type), other->name,
                         type == 'I' ? "n" : "", ehss_type_name(type));
            else
                ehss_log(inst, fmi2Error, "%s: unknown value reference %u (vr[%zu]): %s has no %s "
                         "variable with it", fn, vr[i], i, ehss_model_name(), ehss_type_name(type));
            return fmi2Error;
        }
        if (!set) continue;
        switch (v->causality) {
        case EHSS_C_INPUT:
            break;
        case EHSS_C_PARAMETER:
            if (v->variability == EHSS_V_FIXED && inst->mode != EHSS_INSTANTIATED &&
                inst->mode != EHSS_INIT_MODE) {
                ehss_log(inst, fmi2Error, "%s: %s (vr %u) is a fixed parameter: set it before "
                         "fmi2ExitInitializationMode (the instance is in state %s)", fn, v->name,
                         vr[i], ehss_mode_names[inst->mode]);
                return fmi2Error;
            }
            if (v->variability == EHSS_V_CONSTANT) {
                ehss_log(inst, fmi2Error, "%s: %s (vr %u) is a constant", fn, v->name, vr[i]);
                return fmi2Error;
            }
            break;
        default:
            ehss_log(inst, fmi2Error, "%s: %s (vr %u) is %s %s; only inputs and parameters can be "
                     "set", fn, v->name, vr[i],
                     v->causality == EHSS_C_OUTPUT || v->causality == EHSS_C_INPUT ? "an" : "a",
                     ehss_causality_names[v->causality]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

/* ---- exported FMI 2.0 API ------------------------------------------------- */
EHSS_EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EHSS_EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EHSS_EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String guid, fmi2String resourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn)
{
    ehss_instance tmp, *inst;
    fmi2Status st;
    memset(&tmp, 0, sizeof tmp);
    tmp.logger = functions ? functions->logger : NULL;
    tmp.env = functions ? functions->componentEnvironment : NULL;
    tmp.logging_on = loggingOn != 0;
    snprintf(tmp.name, sizeof tmp.name, "%s", instanceName ? instanceName : "");
    if (!ehss_ensure_loaded()) {
        if (tmp.logger != NULL)
            tmp.logger(tmp.env, tmp.name, fmi2Error, "logStatusError",
                       "ehss-fmi native loader: %s", ehss_error);
        else
            fprintf(stderr, "ehss-fmi native loader: %s\n", ehss_error);
        return NULL;
    }
    if (functions == NULL || functions->logger == NULL) {
        fprintf(stderr, "ehss-fmi native loader: fmi2Instantiate(%s): the callback functions or "
                "their logger are NULL (FMI 2.0 requires a logger)\n", tmp.name);
        return NULL;
    }
    if (instanceName == NULL || instanceName[0] == '\0') {
        ehss_log(&tmp, fmi2Error, "fmi2Instantiate: instanceName is %s",
                 instanceName ? "empty" : "NULL");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        ehss_log(&tmp, fmi2Error, "fmi2Instantiate: fmuType = %d: %s is a co-simulation FMU only",
                 (int)fmuType, ehss_model_name());
        return NULL;
    }
    if (guid == NULL || (ehss_guid[0] != '\0' && strcmp(guid, ehss_guid) != 0)) {
        ehss_log(&tmp, fmi2Error, "fmi2Instantiate: GUID %s does not match this FMU's %s",
                 guid ? guid : "NULL", ehss_guid);
        return NULL;
    }
    if (resourceLocation == NULL) {
        ehss_log(&tmp, fmi2Error, "fmi2Instantiate: fmuResourceLocation is NULL");
        return NULL;
    }
    if (ehss_warning[0] != '\0')
        ehss_log(&tmp, fmi2Warning, "ehss-fmi native loader: %s", ehss_warning);
    if (ehss_notes[0] != '\0') ehss_log(&tmp, fmi2OK, "ehss-fmi native loader: %s", ehss_notes);

    inst = calloc(1, sizeof *inst);
    if (inst == NULL) {
        ehss_log(&tmp, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    *inst = tmp;
    inst->magic = EHSS_INSTANCE_MAGIC;
    inst->mode = EHSS_INSTANTIATED;
    inst->last_successful_time = __builtin_nan("");
    {
        ehss_call call_ = {inst, "fmi2Instantiate", 0, 0};
        ehss_call *saved_ = ehss_current;
        struct sigaction host_sigint, now;
        /* In a native host PythonFMU's first instantiation calls Py_Initialize, which
           installs Python's SIGINT handler; only the interpreter's main thread (PyState's
           idle helper) would act on it, so Ctrl-C would no longer stop the host. Give the
           host its own SIGINT disposition back. */
        int keep_sigint = ehss_python_is_ours && sigaction(SIGINT, NULL, &host_sigint) == 0;
        ehss_current = &call_;
        inst->real = real.fmi2Instantiate(instanceName, fmuType, guid, resourceLocation, functions,
                                          visible, loggingOn);
        if (keep_sigint && sigaction(SIGINT, NULL, &now) == 0 &&
            now.sa_handler != host_sigint.sa_handler)
            sigaction(SIGINT, &host_sigint, NULL);
        ehss_current = saved_;
        if (call_.interrupt) ehss_pending_interrupt = 1;
        st = (fmi2Status)call_.status;
    }
    if (inst->real == NULL || st >= fmi2Error) {
        ehss_log(inst, fmi2Error, "fmi2Instantiate: %s could not be instantiated%s",
                 ehss_model_name(), inst->real == NULL ? " (see the messages above)" : "");
        ehss_fast_drop(inst);
        if (inst->real != NULL) real.fmi2FreeInstance(inst->real);
        free(inst);
        ehss_deliver_interrupt();
        return NULL;
    }
    pthread_mutex_lock(&ehss_registry_lock);
    inst->next = ehss_instances;
    ehss_instances = inst;
    pthread_mutex_unlock(&ehss_registry_lock);
    ehss_deliver_interrupt();
    return inst;
}

static void ehss_release_state(ehss_fmustate *s)
{
    ehss_unlink_state(s);
    if (s->real != NULL && s->owner->mode != EHSS_FATAL && real.fmi2FreeFMUstate != NULL) {
        void *r = s->real;
        real.fmi2FreeFMUstate(s->owner->real, &r);
    }
    s->magic = 0;
    free(s);
}

EHSS_EXPORT void fmi2FreeInstance(fmi2Component c)
{
    ehss_instance *inst = ehss_instance_of(c, "fmi2FreeInstance"), **pp;
    ehss_fmustate *s;
    if (inst == NULL) return;
    /* its FMU states go with it (FMI 2.0: fmi2FreeInstance frees all memory) */
    for (;;) {
        pthread_mutex_lock(&ehss_registry_lock);
        for (s = ehss_states; s != NULL && s->owner != inst; s = s->next) {
        }
        pthread_mutex_unlock(&ehss_registry_lock);
        if (s == NULL) break;
        ehss_release_state(s);
    }
    pthread_mutex_lock(&ehss_registry_lock);
    for (pp = &ehss_instances; *pp != NULL; pp = &(*pp)->next)
        if (*pp == inst) {
            *pp = inst->next;
            break;
        }
    pthread_mutex_unlock(&ehss_registry_lock);
    if (inst->mode != EHSS_FATAL) ehss_fast_drop(inst);
    if (inst->mode != EHSS_FATAL && real.fmi2FreeInstance != NULL) {
        ehss_call call_ = {inst, "fmi2FreeInstance", 0, 0};
        ehss_call *saved_ = ehss_current;
        ehss_current = &call_;
        real.fmi2FreeInstance(inst->real);
        ehss_current = saved_;
        if (call_.interrupt) ehss_pending_interrupt = 1;
    }
    /* after fmi2Fatal PythonFMU has already released the instance's Python objects once;
       freeing it again would release them twice, so it is leaked instead */
    inst->magic = 0;
    free(inst);
    ehss_deliver_interrupt();
}

EHSS_EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                                           const fmi2String cats[])
{
    fmi2Status st;
    EHSS_BEGIN("fmi2SetDebugLogging", EHSS_ANY_BUT_FATAL);
    if (n > 0 && cats == NULL) {
        ehss_log(inst, fmi2Error, "fmi2SetDebugLogging: nCategories = %zu but categories is NULL", n);
        return fmi2Error;
    }
    for (size_t i = 0; i < n; ++i)
        if (cats[i] == NULL) {
            ehss_log(inst, fmi2Error, "fmi2SetDebugLogging: categories[%zu] is NULL", i);
            return fmi2Error;
        }
    inst->logging_on = on != 0;
    EHSS_FORWARD_CALL(inst, "fmi2SetDebugLogging", st, real.fmi2SetDebugLogging(inst->real, on, n, cats));
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol,
                                           fmi2Real t0, fmi2Boolean stopDef, fmi2Real t1)
{
    fmi2Status st;
    EHSS_BEGIN("fmi2SetupExperiment", M(EHSS_INSTANTIATED));
    if (!(t0 == t0) || t0 - t0 != 0.0) {
        ehss_log(inst, fmi2Error, "fmi2SetupExperiment: startTime = %g is not finite", t0);
        return fmi2Error;
    }
    if (stopDef && !(t1 >= t0)) {
        ehss_log(inst, fmi2Error, "fmi2SetupExperiment: stopTime = %.17g is before startTime = %.17g",
                 t1, t0);
        return fmi2Error;
    }
    EHSS_FORWARD_CALL(inst, "fmi2SetupExperiment", st,
                      real.fmi2SetupExperiment(inst->real, tolDef, tol, t0, stopDef, t1));
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    fmi2Status st;
    EHSS_BEGIN("fmi2EnterInitializationMode", M(EHSS_INSTANTIATED));
    EHSS_FORWARD_CALL(inst, "fmi2EnterInitializationMode", st,
                      real.fmi2EnterInitializationMode(inst->real));
    if (st <= fmi2Warning) inst->mode = EHSS_INIT_MODE;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    fmi2Status st;
    EHSS_BEGIN("fmi2ExitInitializationMode", M(EHSS_INIT_MODE));
    EHSS_FORWARD_CALL(inst, "fmi2ExitInitializationMode", st,
                      real.fmi2ExitInitializationMode(inst->real));
    if (st <= fmi2Warning) inst->mode = EHSS_STEP_COMPLETE;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2Terminate(fmi2Component c)
{
    fmi2Status st;
    EHSS_BEGIN("fmi2Terminate", M(EHSS_STEP_COMPLETE));
    EHSS_FORWARD_CALL(inst, "fmi2Terminate", st, real.fmi2Terminate(inst->real));
    if (st <= fmi2Warning) inst->mode = EHSS_TERMINATED;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    fmi2Status st;
    EHSS_BEGIN("fmi2Reset", EHSS_ANY_BUT_FATAL);
    /* PythonFMU makes a new slave object; its constructor binds the fast path again */
    ehss_fast_drop(inst);
    inst->last_successful_time = __builtin_nan("");
    inst->wants_to_terminate = 0;
    EHSS_FORWARD_CALL(inst, "fmi2Reset", st, real.fmi2Reset(inst->real));
    if (st <= fmi2Warning) inst->mode = EHSS_INSTANTIATED;
    EHSS_RETURN(st);
}

#define EHSS_GET_MODES (M(EHSS_INIT_MODE) | M(EHSS_STEP_COMPLETE) | M(EHSS_TERMINATED) | M(EHSS_ERROR))
#define EHSS_SET_MODES (M(EHSS_INSTANTIATED) | M(EHSS_INIT_MODE) | M(EHSS_STEP_COMPLETE))

/* fast_real: 1 for Real, which has a fast path (0: always through PythonFMU) */
#define EHSS_GETTER(fname, ctype, tchar, fast_real)                                                \
    EHSS_EXPORT fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t n,    \
                                 ctype v[])                                                   \
    {                                                                                         \
        fmi2Status st;                                                                        \
        EHSS_BEGIN(#fname, EHSS_GET_MODES);                                                   \
        if (ehss_check_vrs(inst, #fname, tchar, vr, n, v, 0) != fmi2OK) return fmi2Error;     \
        if (n == 0) return fmi2OK;                                                            \
        if ((fast_real) && inst->fast.get_real != NULL)                                    \
            EHSS_FORWARD_CALL(inst, #fname, st, ehss_fast_get_real(inst, vr, n, (fmi2Real *)v)); \
        else                                                                                  \
            EHSS_FORWARD_CALL(inst, #fname, st, real.fname(inst->real, vr, n, v));            \
        EHSS_RETURN(st);                                                                      \
    }
#define EHSS_SETTER(fname, ctype, tchar, fast_real)                                                \
    EHSS_EXPORT fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t n,    \
                                 const ctype v[])                                             \
    {                                                                                         \
        fmi2Status st;                                                                        \
        EHSS_BEGIN(#fname, EHSS_SET_MODES);                                                   \
        if (ehss_check_vrs(inst, #fname, tchar, vr, n, v, 1) != fmi2OK) return fmi2Error;     \
        if (n == 0) return fmi2OK;                                                            \
        if ((fast_real) && inst->fast.set_real != NULL)                                    \
            EHSS_FORWARD_CALL(inst, #fname, st,                                               \
                              ehss_fast_set_real(inst, vr, n, (const fmi2Real *)v));          \
        else                                                                                  \
            EHSS_FORWARD_CALL(inst, #fname, st, real.fname(inst->real, vr, n, v));            \
        EHSS_RETURN(st);                                                                      \
    }
EHSS_GETTER(fmi2GetReal, fmi2Real, 'R', 1)
EHSS_GETTER(fmi2GetInteger, fmi2Integer, 'I', 0)
EHSS_GETTER(fmi2GetBoolean, fmi2Boolean, 'B', 0)
EHSS_GETTER(fmi2GetString, fmi2String, 'S', 0)
EHSS_SETTER(fmi2SetReal, fmi2Real, 'R', 1)
EHSS_SETTER(fmi2SetInteger, fmi2Integer, 'I', 0)
EHSS_SETTER(fmi2SetBoolean, fmi2Boolean, 'B', 0)

EHSS_EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                     const fmi2String v[])
{
    fmi2Status st;
    EHSS_BEGIN("fmi2SetString", EHSS_SET_MODES);
    if (ehss_check_vrs(inst, "fmi2SetString", 'S', vr, n, v, 1) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < n; ++i)
        if (v[i] == NULL) {
            ehss_log(inst, fmi2Error, "fmi2SetString: value[%zu] is NULL", i);
            return fmi2Error;
        }
    if (n == 0) return fmi2OK;
    EHSS_FORWARD_CALL(inst, "fmi2SetString", st, real.fmi2SetString(inst->real, vr, n, v));
    EHSS_RETURN(st);
}

/* ---- FMU states: the loader hands out its own handles ----------------------- */
#define EHSS_STATE_MODES EHSS_ANY_BUT_FATAL

/* The live state behind s for instance inst, or NULL with an error logged. */
static ehss_fmustate *ehss_checked_state(ehss_instance *inst, const char *fn, void *s)
{
    ehss_fmustate *st;
    if (s == NULL) {
        ehss_log(inst, fmi2Error, "%s: the FMU state is NULL", fn);
        return NULL;
    }
    st = ehss_state_of(s);
    if (st == NULL) {
        ehss_log(inst, fmi2Error, "%s: %p is not a live FMU state of %s (freed already, or taken "
                 "from another FMU)", fn, s, ehss_model_name());
        return NULL;
    }
    return st;
}

EHSS_EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    fmi2Status st;
    ehss_fmustate *reuse = NULL, *h;
    void *r = NULL;
    EHSS_BEGIN("fmi2GetFMUstate", EHSS_STATE_MODES);
    if (s == NULL) {
        ehss_log(inst, fmi2Error, "fmi2GetFMUstate: the FMUstate pointer is NULL");
        return fmi2Error;
    }
    if (*s != NULL) { /* FMI 2.0: a previously returned state to overwrite */
        reuse = ehss_checked_state(inst, "fmi2GetFMUstate", *s);
        if (reuse == NULL) return fmi2Error;
    }
    EHSS_FORWARD_CALL(inst, "fmi2GetFMUstate", st, real.fmi2GetFMUstate(inst->real, &r));
    if (st > fmi2Warning || r == NULL) {
        if (r != NULL && st != fmi2Fatal) real.fmi2FreeFMUstate(inst->real, &r);
        EHSS_RETURN(st > fmi2Warning ? st : fmi2Error);
    }
    if (reuse != NULL) {
        void *old = reuse->real;
        if (old != NULL && reuse->owner->mode != EHSS_FATAL)
            real.fmi2FreeFMUstate(reuse->owner->real, &old);
        reuse->owner = inst;
        reuse->real = r;
        reuse->mode = inst->mode;
        EHSS_RETURN(st);
    }
    h = calloc(1, sizeof *h);
    if (h == NULL) {
        real.fmi2FreeFMUstate(inst->real, &r);
        ehss_log(inst, fmi2Error, "fmi2GetFMUstate: out of memory");
        EHSS_RETURN(fmi2Error);
    }
    h->magic = EHSS_STATE_MAGIC;
    h->owner = inst;
    h->real = r;
    h->mode = inst->mode;
    pthread_mutex_lock(&ehss_registry_lock);
    h->next = ehss_states;
    ehss_states = h;
    pthread_mutex_unlock(&ehss_registry_lock);
    *s = h;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s)
{
    fmi2Status st;
    ehss_fmustate *h;
    EHSS_BEGIN("fmi2SetFMUstate", EHSS_STATE_MODES);
    h = ehss_checked_state(inst, "fmi2SetFMUstate", s);
    if (h == NULL) return fmi2Error;
    if (h->mode < 0 || h->mode > EHSS_TERMINATED) {
        ehss_log(inst, fmi2Error, "fmi2SetFMUstate: the state was taken in state %s and cannot be "
                 "restored", h->mode >= 0 && h->mode <= EHSS_FATAL ? ehss_mode_names[h->mode] : "?");
        return fmi2Error;
    }
    EHSS_FORWARD_CALL(inst, "fmi2SetFMUstate", st, real.fmi2SetFMUstate(inst->real, h->real));
    if (st <= fmi2Warning) inst->mode = h->mode;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    ehss_fmustate *h;
    EHSS_BEGIN("fmi2FreeFMUstate", EHSS_STATE_MODES);
    if (s == NULL) {
        ehss_log(inst, fmi2Error, "fmi2FreeFMUstate: the FMUstate pointer is NULL");
        return fmi2Error;
    }
    if (*s == NULL) return fmi2OK; /* FMI 2.0: nothing to free */
    h = ehss_checked_state(inst, "fmi2FreeFMUstate", *s);
    if (h == NULL) return fmi2Error;
    ehss_release_state(h);
    *s = NULL;
    EHSS_RETURN(fmi2OK);
}

EHSS_EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n)
{
    fmi2Status st;
    ehss_fmustate *h;
    size_t inner = 0;
    EHSS_BEGIN("fmi2SerializedFMUstateSize", EHSS_STATE_MODES);
    if (n == NULL) {
        ehss_log(inst, fmi2Error, "fmi2SerializedFMUstateSize: size is NULL");
        return fmi2Error;
    }
    h = ehss_checked_state(inst, "fmi2SerializedFMUstateSize", s);
    if (h == NULL) return fmi2Error;
    EHSS_FORWARD_CALL(inst, "fmi2SerializedFMUstateSize", st,
                      real.fmi2SerializedFMUstateSize(inst->real, h->real, &inner));
    if (st <= fmi2Warning) *n = inner + EHSS_SERIAL_HEADER;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[],
                                             size_t n)
{
    fmi2Status st;
    ehss_fmustate *h;
    size_t inner = 0;
    EHSS_BEGIN("fmi2SerializeFMUstate", EHSS_STATE_MODES);
    h = ehss_checked_state(inst, "fmi2SerializeFMUstate", s);
    if (h == NULL) return fmi2Error;
    if (b == NULL) {
        ehss_log(inst, fmi2Error, "fmi2SerializeFMUstate: the byte array is NULL");
        return fmi2Error;
    }
    EHSS_FORWARD_CALL(inst, "fmi2SerializeFMUstate", st,
                      real.fmi2SerializedFMUstateSize(inst->real, h->real, &inner));
    if (st > fmi2Warning) EHSS_RETURN(st);
    if (n < inner + EHSS_SERIAL_HEADER) {
        ehss_log(inst, fmi2Error, "fmi2SerializeFMUstate: size = %zu but the state needs %zu bytes "
                 "(fmi2SerializedFMUstateSize)", n, inner + EHSS_SERIAL_HEADER);
        EHSS_RETURN(fmi2Error);
    }
    memcpy(b, EHSS_SERIAL_MAGIC, 8);
    b[8] = (fmi2Byte)h->mode;
    EHSS_FORWARD_CALL(inst, "fmi2SerializeFMUstate", st,
                      real.fmi2SerializeFMUstate(inst->real, h->real, b + EHSS_SERIAL_HEADER, inner));
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                               fmi2FMUstate *s)
{
    fmi2Status st;
    ehss_fmustate *reuse = NULL, *h;
    void *r = NULL;
    int mode, mode0;
    EHSS_BEGIN("fmi2DeSerializeFMUstate", EHSS_STATE_MODES);
    mode0 = inst->mode;
    if (s == NULL || (b == NULL && n > 0)) {
        ehss_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: the %s is NULL",
                 s == NULL ? "FMUstate pointer" : "byte array");
        return fmi2Error;
    }
    if (n < EHSS_SERIAL_HEADER || memcmp(b, EHSS_SERIAL_MAGIC, 8) != 0 ||
        (mode = (unsigned char)b[8]) > EHSS_TERMINATED) {
        ehss_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: the %zu bytes are not an FMU state "
                 "serialized by %s (no ehss-fmi state header)", n, ehss_model_name());
        return fmi2Error;
    }
    if (*s != NULL) {
        reuse = ehss_checked_state(inst, "fmi2DeSerializeFMUstate", *s);
        if (reuse == NULL) return fmi2Error;
    }
    EHSS_FORWARD_CALL(inst, "fmi2DeSerializeFMUstate", st,
                      real.fmi2DeSerializeFMUstate(inst->real, b + EHSS_SERIAL_HEADER,
                                                   n - EHSS_SERIAL_HEADER, &r));
    if (st <= fmi2Warning && (r == NULL || r == ehss_py_none)) {
        /* the FMU's runtime rejected the bytes (it logged why) */
        ehss_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: the %zu bytes are not a valid FMU "
                 "state of %s", n, ehss_model_name());
        st = fmi2Error;
    }
    if (st > fmi2Warning) {
        if (r != NULL && st != fmi2Fatal) real.fmi2FreeFMUstate(inst->real, &r);
        if (st == fmi2Error) inst->mode = mode0; /* bad bytes leave the instance as it was */
        EHSS_RETURN(st);
    }
    if (reuse != NULL) {
        void *old = reuse->real;
        if (old != NULL && reuse->owner->mode != EHSS_FATAL)
            real.fmi2FreeFMUstate(reuse->owner->real, &old);
        reuse->owner = inst;
        reuse->real = r;
        reuse->mode = mode;
        EHSS_RETURN(st);
    }
    h = calloc(1, sizeof *h);
    if (h == NULL) {
        real.fmi2FreeFMUstate(inst->real, &r);
        ehss_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        EHSS_RETURN(fmi2Error);
    }
    h->magic = EHSS_STATE_MAGIC;
    h->owner = inst;
    h->real = r;
    h->mode = mode;
    pthread_mutex_lock(&ehss_registry_lock);
    h->next = ehss_states;
    ehss_states = h;
    pthread_mutex_unlock(&ehss_registry_lock);
    *s = h;
    EHSS_RETURN(st);
}

/* ---- stepping and status ----------------------------------------------------- */
EHSS_EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    fmi2Status st;
    EHSS_BEGIN("fmi2DoStep", M(EHSS_STEP_COMPLETE));
    if (inst->fast.do_step != NULL)
        EHSS_FORWARD_CALL(inst, "fmi2DoStep", st, ehss_fast_do_step(inst, t, h));
    else
        EHSS_FORWARD_CALL(inst, "fmi2DoStep", st, real.fmi2DoStep(inst->real, t, h, noSetPrior));
    /* what fmi2GetRealStatus(fmi2LastSuccessfulTime) and fmi2GetBooleanStatus(fmi2Terminated)
       answer (as PythonFMU's binary would: a refused step ends at t and asks to terminate) */
    if (st <= fmi2Warning) {
        inst->last_successful_time = t + h;
    } else if (st == fmi2Discard) {
        inst->last_successful_time = t;
        inst->wants_to_terminate = 1;
    }
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2CancelStep(fmi2Component c)
{
    EHSS_BEGIN("fmi2CancelStep", EHSS_ANY_BUT_FATAL);
    ehss_log(inst, fmi2Error, "fmi2CancelStep: %s steps synchronously (canRunAsynchronuously = "
             "false); there is no step to cancel", ehss_model_name());
    return fmi2Error;
}

static fmi2Status ehss_unsupported(fmi2Component c, const char *fn, const char *flag)
{
    EHSS_BEGIN(fn, EHSS_ANY_BUT_FATAL);
    ehss_log(inst, fmi2Error, "%s: not supported by %s (%s)", fn, ehss_model_name(), flag);
    return fmi2Error;
}

EHSS_EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                                    size_t nu, const fmi2ValueReference z[],
                                                    size_t nz, const fmi2Real dv[], fmi2Real dz[])
{
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return ehss_unsupported(c, "fmi2GetDirectionalDerivative", "providesDirectionalDerivative = false");
}

EHSS_EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                                   size_t n, const fmi2Integer o[], const fmi2Real v[])
{
    (void)vr; (void)n; (void)o; (void)v;
    return ehss_unsupported(c, "fmi2SetRealInputDerivatives", "canInterpolateInputs = false");
}

EHSS_EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                                    size_t n, const fmi2Integer o[], fmi2Real v[])
{
    (void)vr; (void)n; (void)o; (void)v;
    return ehss_unsupported(c, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder = 0");
}

/* own: the status kind the loader answers itself (it tracks the steps, whichever path
   made them), -1 for none; value: the answer */
#define EHSS_STATUS_GETTER(fname, ctype, own, value)                                         \
    EHSS_EXPORT fmi2Status fname(fmi2Component c, const fmi2StatusKind k, ctype *v)          \
    {                                                                                        \
        fmi2Status st;                                                                       \
        EHSS_BEGIN(#fname, EHSS_ANY_BUT_FATAL);                                              \
        if (v == NULL) {                                                                     \
            ehss_log(inst, fmi2Error, "%s: the value pointer is NULL", #fname);              \
            return fmi2Error;                                                                \
        }                                                                                    \
        if ((int)k == (own)) {                                                               \
            *v = (ctype)(value);                                                             \
            return fmi2OK;                                                                   \
        }                                                                                    \
        {                                                                                    \
            int mode_ = inst->mode; /* an unsupported status kind is no error of the      \
                                       instance: it keeps its state */                     \
            EHSS_FORWARD_CALL(inst, #fname, st, real.fname(inst->real, k, v));               \
            if (st == fmi2Error || st == fmi2Discard) inst->mode = mode_;                    \
        }                                                                                    \
        EHSS_RETURN(st);                                                                     \
    }
EHSS_STATUS_GETTER(fmi2GetStatus, fmi2Status, -1, fmi2OK)
EHSS_STATUS_GETTER(fmi2GetRealStatus, fmi2Real, fmi2LastSuccessfulTime, inst->last_successful_time)
EHSS_STATUS_GETTER(fmi2GetIntegerStatus, fmi2Integer, -1, 0)
EHSS_STATUS_GETTER(fmi2GetBooleanStatus, fmi2Boolean, fmi2Terminated, inst->wants_to_terminate)
EHSS_STATUS_GETTER(fmi2GetStringStatus, fmi2String, -1, NULL)
