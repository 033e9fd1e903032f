/*
 * ehss-fmi native loader for PythonFMU co-simulation FMUs (FMI 2.0, Linux): the FMI 2.0
 * front end. Compiled together with pyhost.c (finding libpython, loading the real
 * library, the variable table, logging, the side channel and SIGINT; see pyhost.h).
 *
 * This library is placed in the FMU as binaries/linux64/<id>.so, with the original
 * PythonFMU library renamed to binaries/linux64/<id>_pythonfmu.so. It exports the fmi2
 * co-simulation API, hands the host its own instance and FMU-state handles, tracks the
 * FMI 2.0 state machine, checks every argument against the variable table before any
 * Python runs, and forwards the call to PythonFMU's library through function pointers.
 */
#include "pyhost.h"

#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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

/* ---- binding to the real library and logging (the hooks of pyhost.c) ------- */
int ehss_front_bind(void *handle, const char *path)
{
    if (handle == NULL) {
        memset(&real, 0, sizeof real);
        return 1;
    }
#define EHSS_LOOKUP(name)                                                                    \
    do {                                                                                     \
        *(void **)(&real.name) = dlsym(handle, #name);                                       \
        if (real.name == NULL) {                                                             \
            snprintf(ehss_error, sizeof ehss_error, "%s does not export %s", path, #name);   \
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

/* ---- instances, FMU states and the FMI state machine ----------------------- */
enum { EHSS_INSTANTIATED, EHSS_INIT_MODE, EHSS_STEP_COMPLETE, EHSS_TERMINATED, EHSS_ERROR,
       EHSS_FATAL };
static const char *const ehss_mode_names[] = {"instantiated", "initializationMode", "stepComplete",
                                              "terminated",   "error",              "fatal"};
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
    ehss_handle h; /* first: the registry's link and tag */
    fmi2Component real;
    char name[256];
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    int logging_on;
    int mode;
    double last_successful_time; /* fmi2GetRealStatus(fmi2LastSuccessfulTime) */
    int wants_to_terminate;      /* fmi2GetBooleanStatus(fmi2Terminated) */
    ehss_fast fast;
} ehss_instance;

typedef struct ehss_fmustate {
    ehss_handle h; /* first: the registry's link and tag */
    ehss_instance *owner;
    void *real; /* PythonFMU's state (a Python object) */
    int mode;   /* the instance's mode when the state was taken */
} ehss_fmustate;

static ehss_registry ehss_instances = EHSS_REGISTRY_INIT; /* live ehss_instance handles */
static ehss_registry ehss_states = EHSS_REGISTRY_INIT;    /* live ehss_fmustate handles */

/* Log through the host's logger (pyhost.c's ehss_log ends here). Warnings and worse always
   (as the Reference FMUs do); fmi2OK messages only with logging on. */
void ehss_front_log(void *p, int s, const char *msg)
{
    ehss_instance *inst = p;
    if (inst->logger == NULL) return;
    if (s == fmi2OK && !inst->logging_on) return;
    inst->logger(inst->env, inst->name, (fmi2Status)s, ehss_status_category(s), "%s", msg);
}

/* The instance behind c, or NULL (c NULL, freed or not from this FMU). */
static ehss_instance *ehss_instance_of(fmi2Component c, const char *function)
{
    return (ehss_instance *)ehss_live_instance(&ehss_instances, c, function, "fmi2Component");
}

/* The live FMU state s (of any instance of this FMU), or NULL. */
static ehss_fmustate *ehss_state_of(void *s) { return (ehss_fmustate *)ehss_live(&ehss_states, s); }

static void ehss_unlink_state(ehss_fmustate *s) { ehss_unregister(&ehss_states, &s->h); }

static int ehss_owned_by(const ehss_handle *h, const void *inst)
{
    return ((const ehss_fmustate *)h)->owner == inst;
}

/* Check that `function` may be called in the instance's current mode. */
static const ehss_machine ehss_fmi2_machine = {ehss_mode_names, EHSS_ERROR, EHSS_FATAL,
                                                "fmi2FreeInstance"};

static fmi2Status ehss_allowed(ehss_instance *inst, const char *function, unsigned allowed)
{
    return (fmi2Status)ehss_mode_allows(inst, &ehss_fmi2_machine, inst->mode, function, allowed,
                                        "FMI 2.0 state machine");
}

/* Every fmi2Error the loader returns for a live instance puts it into FMI's error state
   (FMI 2.0, section 2.1.3: "the simulation cannot be continued with this FMU instance"),
   where only fmi2Get*, fmi2Reset, fmi2FreeInstance and the FMU-state functions are allowed
   (fmi2SetFMUstate of a state taken earlier goes back to that state's mode), as the
   Reference FMUs do. A fatal instance stays fatal. */
static fmi2Status ehss_error_state(ehss_instance *inst)
{
    if (inst->mode != EHSS_FATAL) inst->mode = EHSS_ERROR;
    return fmi2Error;
}

#define EHSS_BEGIN(fn, allowed)                                                   \
    ehss_instance *inst = ehss_instance_of(c, fn);                                \
    if (inst == NULL) return fmi2Error;                                           \
    {                                                                             \
        fmi2Status a_ = ehss_allowed(inst, fn, allowed);                          \
        if (a_ == fmi2Error) return ehss_error_state(inst);                       \
        if (a_ != fmi2OK) return a_;                                              \
    }                                                                             \
    if (real.fmi2Instantiate == NULL) return fmi2Error

/* The status of a call forwarded with EHSS_FORWARD_CALL (pyhost.h): what PythonFMU
   returned, raised to what the Python side reported (ehss_loader_report). */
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
    ptrdiff_t (*tuple_size)(ehss_py_object);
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
    EHSS_PY_SYMBOL(tuple_size, "PyTuple_Size");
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
    } else {
        /* a tuple (the slave's cached readers, every call but the first of a value-reference
           array) or a list (as PythonFMU expects). The size of the other kind fails with a
           Python error (SystemError, its message formatted), so the tuple is asked first. */
        ehss_py_object (*item)(ehss_py_object, ptrdiff_t) = ehss_py.tuple_get_item;
        ptrdiff_t size = ehss_py.tuple_size(result);
        if (size < 0) {
            ehss_py.err_clear();
            item = ehss_py.list_get_item;
            size = ehss_py.list_size(result);
        }
        if (size != (ptrdiff_t)n) {
            st = ehss_fast_failed(inst, fn, "get_real did not return a list of nvr values");
            n = 0;
        }
        for (size_t i = 0; i < n; ++i) {
            double x = ehss_py.float_as_double(item(result, (ptrdiff_t)i));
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
    inst->h.magic = EHSS_INSTANCE_MAGIC;
    inst->mode = EHSS_INSTANTIATED;
    inst->last_successful_time = __builtin_nan("");
    {
        ehss_sigint_guard sigint;
        int reported;
        ehss_sigint_save(&sigint);
        EHSS_RECORDED_CALL(inst, "fmi2Instantiate", reported,
                           inst->real = real.fmi2Instantiate(instanceName, fmuType, guid,
                                                             resourceLocation, functions,
                                                             visible, loggingOn));
        ehss_sigint_restore(&sigint);
        st = (fmi2Status)reported;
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
    ehss_register(&ehss_instances, &inst->h);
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
    s->h.magic = 0;
    free(s);
}

EHSS_EXPORT void fmi2FreeInstance(fmi2Component c)
{
    ehss_instance *inst = ehss_instance_of(c, "fmi2FreeInstance");
    ehss_fmustate *s;
    if (inst == NULL) return;
    /* its FMU states go with it (FMI 2.0: fmi2FreeInstance frees all memory) */
    while ((s = (ehss_fmustate *)ehss_find(&ehss_states, ehss_owned_by, inst)) != NULL)
        ehss_release_state(s);
    ehss_unregister(&ehss_instances, &inst->h);
    if (inst->mode != EHSS_FATAL) ehss_fast_drop(inst);
    if (inst->mode != EHSS_FATAL && real.fmi2FreeInstance != NULL) {
        int reported;
        EHSS_RECORDED_CALL(inst, "fmi2FreeInstance", reported, real.fmi2FreeInstance(inst->real));
        (void)reported; /* nothing to return it to */
    }
    /* after fmi2Fatal PythonFMU has already released the instance's Python objects once;
       freeing it again would release them twice, so it is leaked instead */
    inst->h.magic = 0;
    free(inst);
    ehss_deliver_interrupt();
}

EHSS_EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                                           const fmi2String cats[])
{
    fmi2Status st;
    EHSS_BEGIN("fmi2SetDebugLogging", EHSS_ANY_BUT_FATAL);
    if (ehss_check_categories(inst, "fmi2SetDebugLogging", n, cats) != EHSS_ST_OK)
        return ehss_error_state(inst);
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
        return ehss_error_state(inst);
    }
    if (stopDef && !(t1 >= t0)) {
        ehss_log(inst, fmi2Error, "fmi2SetupExperiment: stopTime = %.17g is before startTime = %.17g",
                 t1, t0);
        return ehss_error_state(inst);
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
        if (ehss_check_vrs(inst, #fname, tchar, vr, n, v, 0) != fmi2OK) return ehss_error_state(inst);     \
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
        if (ehss_check_vrs(inst, #fname, tchar, vr, n, v, 1) != fmi2OK) return ehss_error_state(inst);     \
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
    if (ehss_check_vrs(inst, "fmi2SetString", 'S', vr, n, v, 1) != fmi2OK) return ehss_error_state(inst);
    for (size_t i = 0; i < n; ++i)
        if (v[i] == NULL) {
            ehss_log(inst, fmi2Error, "fmi2SetString: value[%zu] is NULL", i);
            return ehss_error_state(inst);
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
        return ehss_error_state(inst);
    }
    if (*s != NULL) { /* FMI 2.0: a previously returned state to overwrite */
        reuse = ehss_checked_state(inst, "fmi2GetFMUstate", *s);
        if (reuse == NULL) return ehss_error_state(inst);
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
        EHSS_RETURN(ehss_error_state(inst));
    }
    h->h.magic = EHSS_STATE_MAGIC;
    h->owner = inst;
    h->real = r;
    h->mode = inst->mode;
    ehss_register(&ehss_states, &h->h);
    *s = h;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s)
{
    fmi2Status st;
    ehss_fmustate *h;
    EHSS_BEGIN("fmi2SetFMUstate", EHSS_STATE_MODES);
    h = ehss_checked_state(inst, "fmi2SetFMUstate", s);
    if (h == NULL) return ehss_error_state(inst);
    if (h->mode < 0 || h->mode > EHSS_TERMINATED) {
        ehss_log(inst, fmi2Error, "fmi2SetFMUstate: the state was taken in state %s and cannot be "
                 "restored", h->mode >= 0 && h->mode <= EHSS_FATAL ? ehss_mode_names[h->mode] : "?");
        return ehss_error_state(inst);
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
        return ehss_error_state(inst);
    }
    if (*s == NULL) return fmi2OK; /* FMI 2.0: nothing to free */
    h = ehss_checked_state(inst, "fmi2FreeFMUstate", *s);
    if (h == NULL) return ehss_error_state(inst);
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
        return ehss_error_state(inst);
    }
    h = ehss_checked_state(inst, "fmi2SerializedFMUstateSize", s);
    if (h == NULL) return ehss_error_state(inst);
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
    if (h == NULL) return ehss_error_state(inst);
    if (b == NULL) {
        ehss_log(inst, fmi2Error, "fmi2SerializeFMUstate: the byte array is NULL");
        return ehss_error_state(inst);
    }
    EHSS_FORWARD_CALL(inst, "fmi2SerializeFMUstate", st,
                      real.fmi2SerializedFMUstateSize(inst->real, h->real, &inner));
    if (st > fmi2Warning) EHSS_RETURN(st);
    if (n < inner + EHSS_SERIAL_HEADER) {
        ehss_log(inst, fmi2Error, "fmi2SerializeFMUstate: size = %zu but the state needs %zu bytes "
                 "(fmi2SerializedFMUstateSize)", n, inner + EHSS_SERIAL_HEADER);
        EHSS_RETURN(ehss_error_state(inst));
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
        return ehss_error_state(inst);
    }
    if (n < EHSS_SERIAL_HEADER || memcmp(b, EHSS_SERIAL_MAGIC, 8) != 0 ||
        (mode = (unsigned char)b[8]) > EHSS_TERMINATED) {
        ehss_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: the %zu bytes are not an FMU state "
                 "serialized by %s (no ehss-fmi state header)", n, ehss_model_name());
        return ehss_error_state(inst);
    }
    if (*s != NULL) {
        reuse = ehss_checked_state(inst, "fmi2DeSerializeFMUstate", *s);
        if (reuse == NULL) return ehss_error_state(inst);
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
        EHSS_RETURN(ehss_error_state(inst));
    }
    h->h.magic = EHSS_STATE_MAGIC;
    h->owner = inst;
    h->real = r;
    h->mode = mode;
    ehss_register(&ehss_states, &h->h);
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
    return ehss_error_state(inst);
}

static fmi2Status ehss_unsupported(fmi2Component c, const char *fn, const char *flag)
{
    EHSS_BEGIN(fn, EHSS_ANY_BUT_FATAL);
    ehss_log(inst, fmi2Error, "%s: not supported by %s (%s)", fn, ehss_model_name(), flag);
    return ehss_error_state(inst);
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
            return ehss_error_state(inst);                                                                \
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
