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
static int ehss_real_library_path(char *out, size_t size)
{
    Dl_info info;
    char self[PATH_MAX];
    size_t n;
    if (dladdr((void *)&ehss_real_library_path, &info) == 0 || info.dli_fname == NULL) {
        snprintf(ehss_error, sizeof ehss_error, "dladdr() cannot locate the loader library");
        return 0;
    }
    if (realpath(info.dli_fname, self) == NULL) snprintf(self, sizeof self, "%s", info.dli_fname);
    n = strlen(self);
    if (n > 3 && strcmp(self + n - 3, ".so") == 0) self[n - 3] = '\0';
    if ((size_t)snprintf(out, size, "%s%s", self, EHSS_REAL_SUFFIX) >= size) {
        snprintf(ehss_error, sizeof ehss_error, "path of the loader library is too long");
        return 0;
    }
    return 1;
}

static int ehss_load_locked(void)
{
    char real_path[PATH_MAX + 64];
    int major, minor;

    ehss_error[0] = ehss_notes[0] = ehss_warning[0] = '\0';
    if (!ehss_real_library_path(real_path, sizeof real_path)) return 0;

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

/* ---- exported FMI 2.0 API ------------------------------------------------- */
EHSS_EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EHSS_EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EHSS_EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String guid, fmi2String resourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn)
{
    fmi2CallbackLogger log = functions ? functions->logger : NULL;
    fmi2ComponentEnvironment env = functions ? functions->componentEnvironment : NULL;
    if (!ehss_ensure_loaded()) {
        if (log != NULL)
            log(env, instanceName, fmi2Error, "logStatusError", "ehss-fmi native loader: %s",
                ehss_error);
        else
            fprintf(stderr, "ehss-fmi native loader: %s\n", ehss_error);
        return NULL;
    }
    if (log != NULL && ehss_warning[0] != '\0')
        log(env, instanceName, fmi2Warning, "logStatusWarning", "ehss-fmi native loader: %s",
            ehss_warning);
    if (log != NULL && loggingOn && ehss_notes[0] != '\0')
        log(env, instanceName, fmi2OK, "logAll", "ehss-fmi native loader: %s", ehss_notes);
    return real.fmi2Instantiate(instanceName, fmuType, guid, resourceLocation, functions, visible,
                                loggingOn);
}

EHSS_EXPORT void fmi2FreeInstance(fmi2Component c)
{
    if (real.fmi2FreeInstance != NULL) real.fmi2FreeInstance(c);
}

#define EHSS_FORWARD(name, ret, err, params, args)          \
    EHSS_EXPORT ret name params                             \
    {                                                       \
        if (real.name == NULL) return err;                  \
        return real.name args;                              \
    }
EHSS_FMI2_FUNCTIONS(EHSS_FORWARD)
#undef EHSS_FORWARD
