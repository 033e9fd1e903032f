/*
 * ehss-fmi native loaders: the shared part (see pyhost.h). Compiled into both the
 * FMI 2.0 loader (loader.c, PythonFMU) and the FMI 3.0 loader (loader3.c, pythonfmu3).
 *
 * The real library (PythonFMU's or pythonfmu3's libpythonfmu-export.so) is not linked
 * against libpython: it expects the process that loads it to already provide the Python
 * C API symbols. That holds inside a Python host (FMPy), but a native C/C++ host fails to
 * load it ("undefined symbol: _Py_NoneStruct") or crashes. On the first instantiation
 * the loader therefore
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
 *   4. dlopens the real library next to itself (found via dladdr) and lets the front
 *      end look up the functions it forwards to (ehss_front_bind).
 *
 * All configuration is baked in at compile time with -D macros (see
 * ehss_fmi.fmu.native.loader). Set EHSS_FMI_LOADER_DEBUG=1 to trace on stderr.
 */
#include "pyhost.h"

#include <dlfcn.h>
#include <limits.h>
#include <link.h>
#include <pthread.h>
#include <stdarg.h>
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

/* ---- state --------------------------------------------------------------- */
static pthread_mutex_t ehss_lock = PTHREAD_MUTEX_INITIALIZER;
static int ehss_state;          /* 0 = not tried, 1 = ready, -1 = failed */
static void *ehss_real_handle;  /* the real (PythonFMU / pythonfmu3) library */
char ehss_error[8192];
char ehss_notes[2 * PATH_MAX + 256];
char ehss_warning[2048];
static wchar_t *ehss_program_name; /* must outlive the interpreter: never freed */
int ehss_python_is_ours;
void *ehss_py_none;
static void (*ehss_real_finalize)(void);
static void (*ehss_py_set_interrupt)(void);

static int ehss_debug_enabled(void)
{
    const char *v = getenv("EHSS_FMI_LOADER_DEBUG");
    return v != NULL && v[0] != '\0' && strcmp(v, "0") != 0;
}

void ehss_trace(const char *fmt, ...)
{
    va_list ap;
    if (!ehss_debug_enabled()) return;
    fputs("ehss-fmi loader: ", stderr);
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
}

void ehss_append(char *buf, size_t size, const char *fmt, ...)
{
    size_t used = strlen(buf);
    va_list ap;
    if (used + 1 >= size) return;
    va_start(ap, fmt);
    vsnprintf(buf + used, size - used, fmt, ap);
    va_end(ap);
}

const char *ehss_status_category(int s)
{
    switch (s) {
    case EHSS_ST_WARNING: return "logStatusWarning";
    case EHSS_ST_DISCARD: return "logStatusDiscard";
    case EHSS_ST_ERROR: return "logStatusError";
    case EHSS_ST_FATAL: return "logStatusFatal";
    default: return "logAll";
    }
}

void ehss_log(void *inst, int status, const char *fmt, ...)
{
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    ehss_trace("%s", msg);
    if (inst != NULL) ehss_front_log(inst, status, msg);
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


/* ---- the model's variables (binaries/<platform>/<id>_variables.txt) -----------
 *
 * Written by ehss_fmi.fmu.native.install_native_loader from modelDescription.xml (see
 * pyhost.h for the format). Without the file the loader checks no value references (and
 * says so at debug level).
 */
const char *const ehss_causality_names[] = {"parameter", "calculatedParameter", "input",
                                            "output",    "local",               "independent",
                                            "structuralParameter"};
const char *const ehss_variability_names[] = {"constant", "fixed", "tunable", "discrete",
                                              "continuous"};
#define EHSS_N_CAUSALITIES 7
#define EHSS_N_VARIABILITIES 5

static ehss_var *ehss_vars;
static size_t ehss_nvars;
int ehss_have_table;
char ehss_guid[128];
static char ehss_model[128];

#define EHSS_MAX_FACTS 16
static struct {
    char key[32];
    char value[96];
} ehss_facts[EHSS_MAX_FACTS];
static int ehss_nfacts;

const char *ehss_model_name(void) { return ehss_model[0] ? ehss_model : "FMU"; }

const char *ehss_table_value(const char *key)
{
    for (int i = 0; i < ehss_nfacts; ++i)
        if (strcmp(ehss_facts[i].key, key) == 0) return ehss_facts[i].value;
    return NULL;
}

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

const ehss_var *ehss_find_var(char type, unsigned vr)
{
    ehss_var key;
    key.type = type;
    key.vr = vr;
    return bsearch(&key, ehss_vars, ehss_nvars, sizeof key, ehss_var_cmp);
}

const ehss_var *ehss_find_any_type(unsigned vr)
{
    for (size_t i = 0; i < ehss_nvars; ++i)
        if (ehss_vars[i].vr == vr) return &ehss_vars[i];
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
        unsigned long nvalues = 1;
        char type, caus[32], var[32], name[128];
        int fields;
        if (strncmp(line, "guid ", 5) == 0) {
            sscanf(line + 5, "%127s", ehss_guid);
        } else if (strncmp(line, "model ", 6) == 0) {
            sscanf(line + 6, "%127s", ehss_model);
        } else if ((fields = sscanf(line, "var %u %c %31s %31s %127s %lu", &vr, &type, caus, var,
                                    name, &nvalues)) >= 5) {
            int c = ehss_lookup_name(ehss_causality_names, EHSS_N_CAUSALITIES, caus);
            int v = ehss_lookup_name(ehss_variability_names, EHSS_N_VARIABILITIES, var);
            if (c < 0 || v < 0 || nvalues == 0) continue;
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
            ehss_vars[ehss_nvars].nvalues = fields == 6 ? (size_t)nvalues : 1;
            snprintf(ehss_vars[ehss_nvars].name, sizeof ehss_vars[ehss_nvars].name, "%s", name);
            ++ehss_nvars;
        } else if (ehss_nfacts < EHSS_MAX_FACTS &&
                   sscanf(line, "%31s %95[^\n]", ehss_facts[ehss_nfacts].key,
                          ehss_facts[ehss_nfacts].value) == 2 &&
                   strcmp(ehss_facts[ehss_nfacts].key, "var") != 0) {
            ++ehss_nfacts;
        }
    }
    fclose(f);
    qsort(ehss_vars, ehss_nvars, sizeof *ehss_vars, ehss_var_cmp);
    ehss_have_table = 1;
    ehss_trace("%zu variables read from %s", ehss_nvars, path);
}

/* ---- loading the real library --------------------------------------------- */
/* <path of this library minus ".so"><suffix>, e.g. the renamed real library. */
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

static pid_t ehss_loading_pid; /* the process that loaded the real library */

static void ehss_finalize_real(void)
{
    if (ehss_real_handle != NULL && ehss_real_finalize != NULL) ehss_real_finalize();
}

/* An exit handler (on_exit: it gets exit()'s status). In a process forked after the
   real library was loaded (a supervised child, a sweep run's child), ended by exit()
   (an FMU's own exit(), or the interpreter's normal end): the real library's PyState
   owns a worker thread that only the parent has, and its destructor, among the exit
   handlers that follow, joins that thread: SIGSEGV (or a hang) in place of the status
   exit() was given. So a forked process ends here with that status, its C streams
   flushed, without the exit handlers it inherited from the parent (docs/fmus.md, "Exit"). */
static void ehss_at_exit(int status, void *unused)
{
    (void)unused;
    if (getpid() != ehss_loading_pid) {
        fflush(NULL);
        _exit(status);
    }
    ehss_finalize_real();
}

static int ehss_load_locked(void)
{
    char real_path[PATH_MAX + 64];
    char table_path[PATH_MAX + 64];
    int major, minor;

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
        snprintf(ehss_error, sizeof ehss_error, "cannot load the real FMU library %s: %s",
                 real_path, e ? e : "unknown error");
        return 0;
    }
    if (!ehss_front_bind(ehss_real_handle, real_path)) return 0;
    /* The real library (PythonFMU's, and pythonfmu3's, which is a fork of it) keeps its
       Python state in a static std::shared_ptr<PyState>
       whose C++ destructor runs among the exit handlers, and a destructor function
       (finalizePythonInterpreter, "pyState = nullptr") that runs later, in _dl_fini, on
       the destroyed shared_ptr: a write into freed memory that aborts the process at exit
       ("corrupted double-linked list") once enough such libraries are loaded. Exit
       handlers run last-registered first, so this one, registered after the library's
       own, resets pyState before its destructor runs; both later steps are then no-ops.
       (On dlclose of this loader glibc runs the handler too, which is as harmless.) */
    *(void **)(&ehss_real_finalize) = dlsym(ehss_real_handle, "finalizePythonInterpreter");
    ehss_loading_pid = getpid();
    /* Once loaded, stay loaded (and so does the real library): a host that unloads
       and reloads the FMU per instance (FMPy's freeInstance does) would otherwise pay
       about 10 kB of RSS per cycle, and a native host's interpreter would be finalized
       and initialized again each time. Staying loaded also keeps the on_exit handler
       (not tied to this library, unlike atexit's) valid; if this library cannot be
       pinned, the handler is an atexit one (run at dlclose too) without the fork case. */
    {
        Dl_info self;
        void *pinned = NULL;
        if (dladdr((void *)&ehss_at_exit, &self) != 0 && self.dli_fname != NULL)
            pinned = dlopen(self.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
        if (pinned != NULL)
            on_exit(ehss_at_exit, NULL);
        else if (ehss_real_finalize != NULL)
            atexit(ehss_finalize_real);
    }
    /* the Python runtime's pieces the loader uses itself (libpython is global by now) */
    *(void **)(&ehss_py_set_interrupt) = dlsym(RTLD_DEFAULT, "PyErr_SetInterrupt");
    ehss_py_none = dlsym(RTLD_DEFAULT, "_Py_NoneStruct");
    return 1;
}

int ehss_ensure_loaded(void)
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
            (void)ehss_front_bind(NULL, NULL);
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

/* ---- forwarded calls, the side channel of the FMU's Python runtime (fmu/runtime.py)
   and SIGINT ------------------------------------------------------------------------ */
__thread ehss_call *ehss_current;
__thread int ehss_pending_interrupt;

void ehss_deliver_interrupt(void)
{
    if (ehss_pending_interrupt) {
        ehss_pending_interrupt = 0;
        if (ehss_py_set_interrupt != NULL) ehss_py_set_interrupt();
    }
}

void ehss_sigint_save(ehss_sigint_guard *g)
{
    g->keep = ehss_python_is_ours && sigaction(SIGINT, NULL, &g->host) == 0;
}

void ehss_sigint_restore(const ehss_sigint_guard *g)
{
    struct sigaction now;
    if (g->keep && sigaction(SIGINT, NULL, &now) == 0 && now.sa_handler != g->host.sa_handler)
        sigaction(SIGINT, &g->host, NULL);
}

/* The status the current call returns is at least `status`; `message` (may be NULL) is
   logged at once through the host's logger. Ignored outside a forwarded call. */
EHSS_EXPORT void ehss_loader_report(int status, const char *message)
{
    ehss_call *call = ehss_current;
    if (call == NULL) return;
    if (status < EHSS_ST_OK) status = EHSS_ST_OK;
    if (status > EHSS_ST_ERROR) status = EHSS_ST_ERROR; /* fatal is for a corrupted instance only */
    if (status > call->status) call->status = status;
    if (message != NULL && message[0] != '\0') ehss_log(call->inst, status, "%s", message);
}

/* Log `message` with `status` through the host's logger without changing the status of
   the current call (what PythonFMU's log queue does; OK messages only with logging on).
   Ignored outside a forwarded call. */
EHSS_EXPORT void ehss_loader_log(int status, const char *message)
{
    ehss_call *call = ehss_current;
    if (call == NULL || message == NULL || message[0] == '\0') return;
    if (status < EHSS_ST_OK || status > EHSS_ST_FATAL) status = EHSS_ST_ERROR;
    ehss_log(call->inst, status, "%s", message);
}

/* A SIGINT arrived while the FMU's Python code ran: re-deliver it after the call. */
EHSS_EXPORT void ehss_loader_request_interrupt(void)
{
    if (ehss_current != NULL) ehss_current->interrupt = 1;
}

/* 1 inside a forwarded call on this thread (the runtime checks that it found the right library). */
EHSS_EXPORT int ehss_loader_in_call(void) { return ehss_current != NULL; }

/* ---- handles ------------------------------------------------------------- */
void ehss_register(ehss_registry *r, ehss_handle *h)
{
    pthread_mutex_lock(&r->lock);
    h->next = r->head;
    r->head = h;
    pthread_mutex_unlock(&r->lock);
}

void ehss_unregister(ehss_registry *r, ehss_handle *h)
{
    ehss_handle **pp;
    pthread_mutex_lock(&r->lock);
    for (pp = &r->head; *pp != NULL; pp = &(*pp)->next)
        if (*pp == h) {
            *pp = h->next;
            break;
        }
    pthread_mutex_unlock(&r->lock);
}

ehss_handle *ehss_live(ehss_registry *r, const void *p)
{
    ehss_handle *h;
    pthread_mutex_lock(&r->lock);
    for (h = r->head; h != NULL && (const void *)h != p; h = h->next) {
    }
    pthread_mutex_unlock(&r->lock);
    return h;
}

ehss_handle *ehss_live_instance(ehss_registry *r, const void *p, const char *function,
                                const char *kind)
{
    ehss_handle *h;
    if (p == NULL) {
        ehss_trace("%s: %s is NULL", function, kind);
        return NULL;
    }
    h = ehss_live(r, p);
    if (h == NULL) ehss_trace("%s: %p is not a live instance of this FMU", function, p);
    return h;
}

ehss_handle *ehss_find(ehss_registry *r, int (*match)(const ehss_handle *, const void *),
                       const void *arg)
{
    ehss_handle *h;
    pthread_mutex_lock(&r->lock);
    for (h = r->head; h != NULL && !match(h, arg); h = h->next) {
    }
    pthread_mutex_unlock(&r->lock);
    return h;
}

/* ---- the FMI state machine ------------------------------------------------ */
int ehss_mode_allows(void *inst, const ehss_machine *machine, int mode, const char *function,
                     unsigned allowed, const char *context)
{
    char list[256]; /* the allowed states, for the message (set only if needed: every FMI
                       call passes here) */
    if (mode == machine->fatal_mode) {
        ehss_log(inst, EHSS_ST_FATAL, "%s: the instance was corrupted by an earlier fatal error; "
                 "only %s is possible", function, machine->free_function);
        return EHSS_ST_FATAL;
    }
    if (allowed & M(mode)) return EHSS_ST_OK;
    list[0] = '\0';
    for (int m = 0; m <= machine->error_mode; ++m)
        if (allowed & M(m))
            ehss_append(list, sizeof list, "%s%s", list[0] ? ", " : "", machine->names[m]);
    ehss_log(inst, EHSS_ST_ERROR, "%s called in state %s; allowed in: %s (%s)", function,
             machine->names[mode], list[0] ? list : "none", context);
    return EHSS_ST_ERROR;
}

int ehss_check_categories(void *inst, const char *fn, size_t n, const char *const cats[])
{
    if (n > 0 && cats == NULL) {
        ehss_log(inst, EHSS_ST_ERROR, "%s: nCategories = %zu but categories is NULL", fn, n);
        return EHSS_ST_ERROR;
    }
    for (size_t i = 0; i < n; ++i)
        if (cats[i] == NULL) {
            ehss_log(inst, EHSS_ST_ERROR, "%s: categories[%zu] is NULL", fn, i);
            return EHSS_ST_ERROR;
        }
    return EHSS_ST_OK;
}
