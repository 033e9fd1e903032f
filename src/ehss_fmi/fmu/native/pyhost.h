/*
 * ehss-fmi native loaders: the parts shared by the FMI 2.0 (loader.c) and FMI 3.0
 * (loader3.c) front ends, implemented in pyhost.c.
 *
 *   - finding and loading libpython in a native host, and the real (PythonFMU /
 *     pythonfmu3) library next to the loader (ehss_ensure_loaded);
 *   - the exit handler that keeps the real library from aborting the process at exit;
 *   - the variable table <id>_variables.txt (ehss_find_var);
 *   - tracing ($EHSS_FMI_LOADER_DEBUG) and logging through the front end (ehss_log);
 *   - the call record of a forwarded call, the side channel of the FMU's Python runtime
 *     (ehss_loader_report, ehss_loader_request_interrupt, ehss_loader_in_call) and the
 *     re-delivery of a SIGINT deferred during a call.
 *
 * The statuses are ints with the values that fmi2Status and fmi3Status share
 * (OK 0, Warning 1, Discard 2, Error 3, Fatal 4).
 */
#ifndef EHSS_PYHOST_H
#define EHSS_PYHOST_H

#define _GNU_SOURCE
#include <pthread.h>
#include <signal.h>
#include <stddef.h>

#define EHSS_EXPORT __attribute__((visibility("default")))

enum { EHSS_ST_OK, EHSS_ST_WARNING, EHSS_ST_DISCARD, EHSS_ST_ERROR, EHSS_ST_FATAL };

/* ---- messages ------------------------------------------------------------ */
extern char ehss_error[8192]; /* why loading failed */
extern char ehss_notes[];     /* how Python was found (debug log) */
extern char ehss_warning[];   /* version mismatch etc. */

void ehss_trace(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void ehss_append(char *buf, size_t size, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

/* Format, trace, and hand the message to the front end's ehss_front_log (inst may be NULL). */
void ehss_log(void *inst, int status, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
/* "logStatusError" etc.: the log category of a status (as the Reference FMUs use them). */
const char *ehss_status_category(int status);
/* Provided by each front end: log `msg` through the host's logger of instance `inst`. */
void ehss_front_log(void *inst, int status, const char *msg);

/* ---- loading ------------------------------------------------------------- */
/* Provided by each front end: look up its functions in the real library `handle`
   (on failure: write ehss_error, return 0), or clear them (handle NULL). */
int ehss_front_bind(void *handle, const char *path);

/* Load Python (if the host has none), the variable table and the real library, once per
   process; 1 when ready. On failure ehss_error says why. */
int ehss_ensure_loaded(void);
extern int ehss_python_is_ours; /* 1: the loader loaded libpython (a native host) */
extern void *ehss_py_none;      /* Python's None, or NULL */

/* In a native host the real library's first instantiation calls Py_Initialize, which
   installs Python's SIGINT handler; only the interpreter's main thread (PyState's idle
   helper) would act on it, so Ctrl-C would no longer stop the host. These two, around
   the real instantiate, give the host its own SIGINT disposition back. */
typedef struct {
    int keep;
    struct sigaction host;
} ehss_sigint_guard;
void ehss_sigint_save(ehss_sigint_guard *g);
void ehss_sigint_restore(const ehss_sigint_guard *g);

/* ---- the variable table (binaries/<platform>/<id>_variables.txt) ------------
 *   guid <guid or instantiationToken>
 *   model <modelName>
 *   var <vr> <type letter> <causality> <variability> <name> [<number of values>]
 *   <key> <value>      (front-end specific facts, e.g. "continuous_states 4")
 */
enum { EHSS_C_PARAMETER, EHSS_C_CALCULATED, EHSS_C_INPUT, EHSS_C_OUTPUT, EHSS_C_LOCAL,
       EHSS_C_INDEPENDENT, EHSS_C_STRUCTURAL };
enum { EHSS_V_CONSTANT, EHSS_V_FIXED, EHSS_V_TUNABLE, EHSS_V_DISCRETE, EHSS_V_CONTINUOUS };
extern const char *const ehss_causality_names[];
extern const char *const ehss_variability_names[];
typedef struct {
    unsigned vr;
    char type;
    unsigned char causality, variability;
    size_t nvalues; /* 1 for a scalar, the number of elements of an array */
    char name[128];
} ehss_var;

extern int ehss_have_table;
extern char ehss_guid[128];
const char *ehss_model_name(void);
/* The value of a "<key> <value>" line of the table (without the newline), or NULL. */
const char *ehss_table_value(const char *key);
/* The variable of `type` with value reference vr, or NULL. */
const ehss_var *ehss_find_var(char type, unsigned vr);
/* The variable of any type with value reference vr, or NULL. */
const ehss_var *ehss_find_any_type(unsigned vr);

/* ---- forwarded calls and the side channel --------------------------------- */
/* One forwarded call in progress on this thread (what the Python side reports into). */
typedef struct {
    void *inst;
    const char *function;
    int status;
    int interrupt;
} ehss_call;
extern __thread ehss_call *ehss_current;
extern __thread int ehss_pending_interrupt;

/* The host sees a SIGINT that arrived during the call only now, in its own code. */
void ehss_deliver_interrupt(void);

/* Run `expr` (a call into the real library or the fast path) with the call record set, so
   that what the Python side reports lands in it; then `merge(inst, fn, status, &record)`
   (the front end's) gives the status, and a deferred SIGINT is noted for EHSS_RETURN. */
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

/* Run the statements `body` (an instantiation or a free by the real library) with the call
   record of `inst_` set; `status_var` gets the status the Python side reported, and a
   deferred SIGINT is noted (delivered by the caller with ehss_deliver_interrupt). */
#define EHSS_RECORDED_CALL(inst_, fn, status_var, body)                              \
    do {                                                                             \
        ehss_call call_ = {(inst_), (fn), 0, 0};                                     \
        ehss_call *saved_ = ehss_current;                                            \
        ehss_current = &call_;                                                       \
        body;                                                                        \
        ehss_current = saved_;                                                       \
        if (call_.interrupt) ehss_pending_interrupt = 1;                             \
        status_var = call_.status;                                                   \
    } while (0)

/* Return `st` after re-delivering a SIGINT deferred during the call. */
#define EHSS_RETURN(st)                   \
    do {                                  \
        __typeof__(st) r_ = (st);         \
        ehss_deliver_interrupt();         \
        return r_;                        \
    } while (0)

/* ---- the FMI state machine ------------------------------------------------ */
/* A front end's state machine: its mode names (indexed by mode, up to fatal), its error and
   fatal modes, and the function a corrupted instance still allows. */
typedef struct {
    const char *const *names;
    int error_mode, fatal_mode;
    const char *free_function;
} ehss_machine;
/* EHSS_ST_OK if `function` may be called in `mode` (`allowed`: a mask of M(mode)); else it
   logs why and returns EHSS_ST_FATAL for a corrupted (fatal) instance, EHSS_ST_ERROR
   otherwise: "<function> called in state <mode>; allowed in: <modes> (<context>)". */
int ehss_mode_allows(void *inst, const ehss_machine *machine, int mode, const char *function,
                     unsigned allowed, const char *context);

/* EHSS_ST_OK if the n logging categories of <fn>SetDebugLogging are there, else an error
   logged ("categories is NULL", "categories[i] is NULL") and EHSS_ST_ERROR. */
int ehss_check_categories(void *inst, const char *fn, size_t n, const char *const cats[]);

/* ---- handles: the instances and FMU states a front end gives the host -------- */
/* A front end's instance and FMU-state structs start with an ehss_handle, and a registry
   keeps the live ones: a pointer from the host is used only if it is one of them, so a
   freed, foreign or garbage handle is refused without being dereferenced. */
typedef struct ehss_handle {
    unsigned magic; /* the front end's tag while live, 0 once freed */
    struct ehss_handle *next;
} ehss_handle;
typedef struct {
    pthread_mutex_t lock;
    ehss_handle *head;
} ehss_registry;
#define EHSS_REGISTRY_INIT {PTHREAD_MUTEX_INITIALIZER, NULL}

void ehss_register(ehss_registry *r, ehss_handle *h);
void ehss_unregister(ehss_registry *r, ehss_handle *h);
/* p if it is a live handle of r, else NULL (p is compared, never dereferenced). */
ehss_handle *ehss_live(ehss_registry *r, const void *p);
/* The live instance behind the host's pointer p, or NULL, traced as "<function>: <kind> is
   NULL" or "... is not a live instance of this FMU". */
ehss_handle *ehss_live_instance(ehss_registry *r, const void *p, const char *function,
                                const char *kind);
/* The first live handle of r for which match(h, arg) is true, or NULL. */
ehss_handle *ehss_find(ehss_registry *r, int (*match)(const ehss_handle *, const void *),
                       const void *arg);

#define M(x) (1u << (x))

#endif
