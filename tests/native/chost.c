/*
 * Minimal native FMI 2.0 co-simulation host used as a test harness.
 *
 * Usage: chost [--repeat N] <unpacked-fmu-dir> <modelIdentifier> <guid> <stopTime> <stepSize> <vr>...
 *
 * It dlopens <dir>/binaries/linux64/<modelIdentifier>.so (RTLD_LOCAL, as most
 * native importers do), runs Instantiate / SetupExperiment / Enter- and
 * ExitInitializationMode / DoStep... / Terminate / FreeInstance, and prints one
 * CSV line per communication point: time followed by the values of the real
 * variables with the given value references, in "%.17g" format.
 *
 * The host deliberately contains no Python: it is linked without libpython.
 * With --repeat N the whole cycle (dlopen ... dlclose) is done N times in one
 * process, as a host that unloads and reloads an FMU does.
 *
 * Exit codes: 0 success, 2 usage, 3 dlopen/dlsym failure, 4 an FMI call failed.
 *
 * With --status-cases <unpacked-fmu-dir> <modelIdentifier> <guid> <vr input> <vr output>
 * <vr parameter> <bad parameter value> it instead runs the misuse cases of the FMI status
 * tests (unknown value reference, NULL arrays and component, set on an output, calls out
 * of order, an invalid parameter, freed and foreign FMU states, garbage to deserialize,
 * free after an error and a new instance after it) and prints "<case> <status>" per case.
 */
#include <dlfcn.h>
#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;

typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

static void host_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    va_list ap;
    (void)env;
    fprintf(stderr, "[fmu %s status=%d %s] ", name ? name : "?", (int)status,
            category ? category : "");
    va_start(ap, message);
    vfprintf(stderr, message ? message : "", ap);
    va_end(ap);
    fputc('\n', stderr);
}

static void *sym(void *lib, const char *name)
{
    void *p = dlsym(lib, name);
    if (p == NULL) {
        fprintf(stderr, "chost: missing symbol %s: %s\n", name, dlerror());
        exit(3);
    }
    return p;
}

#define CHECK(call)                                                         \
    do {                                                                    \
        fmi2Status st_ = (call);                                            \
        if (st_ > fmi2Warning) {                                            \
            fprintf(stderr, "chost: %s returned status %d\n", #call, st_); \
            return 4;                                                       \
        }                                                                   \
    } while (0)

static int run_once(int argc, char **argv);
static int status_cases(int argc, char **argv);

int main(int argc, char **argv)
{
    int repeat = 1;
    if (argc > 1 && strcmp(argv[1], "--status-cases") == 0) return status_cases(argc - 1, argv + 1);
    if (argc > 2 && strcmp(argv[1], "--repeat") == 0) {
        repeat = atoi(argv[2]);
        argv[2] = argv[0];
        argv += 2;
        argc -= 2;
    }
    for (int r = 0; r < repeat; ++r) {
        int rc = run_once(argc, argv);
        if (rc != 0) return rc;
    }
    return 0;
}

static int run_once(int argc, char **argv)
{
    char lib_path[PATH_MAX];
    char resource_uri[PATH_MAX + 16];
    if (argc < 6) {
        fprintf(stderr, "usage: %s <fmu-dir> <modelIdentifier> <guid> <stopTime> <stepSize> <vr>...\n", argv[0]);
        return 2;
    }
    const char *dir = argv[1];
    const char *ident = argv[2];
    const char *guid = argv[3];
    double stop = strtod(argv[4], NULL);
    double h = strtod(argv[5], NULL);
    int nvr = argc - 6;
    fmi2ValueReference *vrs = calloc((size_t)(nvr > 0 ? nvr : 1), sizeof *vrs);
    fmi2Real *vals = calloc((size_t)(nvr > 0 ? nvr : 1), sizeof *vals);
    for (int i = 0; i < nvr; ++i) vrs[i] = (fmi2ValueReference)strtoul(argv[6 + i], NULL, 10);

    snprintf(lib_path, sizeof lib_path, "%s/binaries/linux64/%s.so", dir, ident);
    snprintf(resource_uri, sizeof resource_uri, "file://%s/resources", dir);

    void *lib = dlopen(lib_path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "chost: dlopen failed: %s\n", dlerror());
        return 3;
    }

    fmi2Component (*Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                 const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean) =
        sym(lib, "fmi2Instantiate");
    fmi2Status (*SetupExperiment)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real) =
        sym(lib, "fmi2SetupExperiment");
    fmi2Status (*EnterInit)(fmi2Component) = sym(lib, "fmi2EnterInitializationMode");
    fmi2Status (*ExitInit)(fmi2Component) = sym(lib, "fmi2ExitInitializationMode");
    fmi2Status (*DoStep)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean) = sym(lib, "fmi2DoStep");
    fmi2Status (*GetReal)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *) =
        sym(lib, "fmi2GetReal");
    fmi2Status (*Terminate)(fmi2Component) = sym(lib, "fmi2Terminate");
    void (*FreeInstance)(fmi2Component) = sym(lib, "fmi2FreeInstance");
    const char *(*GetVersion)(void) = sym(lib, "fmi2GetVersion");

    fprintf(stderr, "chost: fmi2GetVersion() = %s\n", GetVersion());

    fmi2CallbackFunctions cb = {host_logger, calloc, free, NULL, NULL};
    fmi2Component c = Instantiate("instance", fmi2CoSimulation, guid, resource_uri, &cb, 0, 1);
    if (c == NULL) {
        fprintf(stderr, "chost: fmi2Instantiate returned NULL\n");
        return 4;
    }
    CHECK(SetupExperiment(c, 0, 0.0, 0.0, 1, stop));
    CHECK(EnterInit(c));
    CHECK(ExitInit(c));

    long n = (long)(stop / h + 0.5);
    for (long i = 0; i <= n; ++i) {
        double t = (double)i * h;
        CHECK(GetReal(c, vrs, (size_t)nvr, vals));
        printf("%.17g", t);
        for (int k = 0; k < nvr; ++k) printf(",%.17g", vals[k]);
        printf("\n");
        if (i < n) CHECK(DoStep(c, t, h, 1));
    }
    CHECK(Terminate(c));
    FreeInstance(c);
    dlclose(lib);
    free(vrs);
    free(vals);
    return 0;
}

typedef void *fmi2FMUstate;
typedef char fmi2Byte;

#define CASE(name, call) printf("%s %d\n", name, (int)(call)); fflush(stdout)

static int status_cases(int argc, char **argv)
{
    char lib_path[PATH_MAX];
    char resource_uri[PATH_MAX + 16];
    if (argc < 8) {
        fprintf(stderr, "usage: chost --status-cases <fmu-dir> <id> <guid> <vr-in> <vr-out> <vr-par> <bad>\n");
        return 2;
    }
    const char *dir = argv[1], *ident = argv[2], *guid = argv[3];
    fmi2ValueReference vin = (fmi2ValueReference)strtoul(argv[4], NULL, 10);
    fmi2ValueReference vout = (fmi2ValueReference)strtoul(argv[5], NULL, 10);
    fmi2ValueReference vpar = (fmi2ValueReference)strtoul(argv[6], NULL, 10);
    double bad = strtod(argv[7], NULL);
    snprintf(lib_path, sizeof lib_path, "%s/binaries/linux64/%s.so", dir, ident);
    snprintf(resource_uri, sizeof resource_uri, "file://%s/resources", dir);
    void *lib = dlopen(lib_path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "chost: dlopen failed: %s\n", dlerror());
        return 3;
    }
    fmi2Component (*Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                 const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean) =
        sym(lib, "fmi2Instantiate");
    fmi2Status (*SetupExperiment)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real) =
        sym(lib, "fmi2SetupExperiment");
    fmi2Status (*EnterInit)(fmi2Component) = sym(lib, "fmi2EnterInitializationMode");
    fmi2Status (*ExitInit)(fmi2Component) = sym(lib, "fmi2ExitInitializationMode");
    fmi2Status (*DoStep)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean) = sym(lib, "fmi2DoStep");
    fmi2Status (*GetReal)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *) =
        sym(lib, "fmi2GetReal");
    fmi2Status (*GetInteger)(fmi2Component, const fmi2ValueReference *, size_t, int *) =
        sym(lib, "fmi2GetInteger");
    fmi2Status (*SetReal)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2Real *) =
        sym(lib, "fmi2SetReal");
    fmi2Status (*GetState)(fmi2Component, fmi2FMUstate *) = sym(lib, "fmi2GetFMUstate");
    fmi2Status (*SetState)(fmi2Component, fmi2FMUstate) = sym(lib, "fmi2SetFMUstate");
    fmi2Status (*FreeState)(fmi2Component, fmi2FMUstate *) = sym(lib, "fmi2FreeFMUstate");
    fmi2Status (*DeSerialize)(fmi2Component, const fmi2Byte *, size_t, fmi2FMUstate *) =
        sym(lib, "fmi2DeSerializeFMUstate");
    fmi2Status (*Reset)(fmi2Component) = sym(lib, "fmi2Reset");
    fmi2Status (*Terminate)(fmi2Component) = sym(lib, "fmi2Terminate");
    void (*FreeInstance)(fmi2Component) = sym(lib, "fmi2FreeInstance");

    /* logging off: error messages must reach the logger all the same */
    fmi2CallbackFunctions cb = {host_logger, calloc, free, NULL, NULL};
    fmi2Component c = Instantiate("cases", fmi2CoSimulation, guid, resource_uri, &cb, 0, 0);
    if (c == NULL) {
        fprintf(stderr, "chost: fmi2Instantiate returned NULL\n");
        return 4;
    }
    fmi2Real v = 0.0, one = 1.0;
    fmi2ValueReference unknown = 99999;
    int iv = 0;
    CASE("instantiate_wrong_guid", Instantiate("x", fmi2CoSimulation, "{wrong}", resource_uri, &cb, 0, 0) == NULL ? 3 : 0);
    /* every fmi2Error puts the instance into FMI's error state (only get, reset, free and
       the FMU-state functions then); the cases leave it by reset or by restoring a state */
    CASE("do_step_before_init", DoStep(c, 0.0, 1e-3, 1));
    CASE("setup_experiment_in_error_state", SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0));
    CASE("reset_after_order_error", Reset(c));
    CASE("get_real_before_init", GetReal(c, &vout, 1, &v));
    CASE("reset_after_get_error", Reset(c));
    CASE("setup_experiment", SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0));
    CASE("enter_init", EnterInit(c));
    fmi2FMUstate in_init = NULL;
    CASE("get_state_in_init", GetState(c, &in_init));
    CASE("set_real_output", SetReal(c, &vout, 1, &one));
    CASE("get_real_in_error_state", GetReal(c, &vout, 1, &v)); /* for debugging: allowed */
    CASE("restore_after_set_real_output", SetState(c, in_init));
    CASE("get_real_unknown_vr", GetReal(c, &unknown, 1, &v));
    CASE("restore_after_unknown_vr", SetState(c, in_init));
    CASE("get_integer_of_real", GetInteger(c, &vout, 1, &iv));
    CASE("restore_after_integer_of_real", SetState(c, in_init));
    CASE("get_real_null_values", GetReal(c, &vout, 1, NULL));
    CASE("restore_after_null_values", SetState(c, in_init));
    CASE("get_real_null_vrs", GetReal(c, NULL, 2, &v));
    CASE("restore_after_null_vrs", SetState(c, in_init));
    CASE("get_real_null_component", GetReal(NULL, &vout, 1, &v));
    CASE("get_real_freed_component", GetReal((fmi2Component)&cb, &vout, 1, &v));
    CASE("free_init_state", FreeState(c, &in_init));
    CASE("set_bad_parameter", SetReal(c, &vpar, 1, &bad));
    CASE("exit_init_bad_parameter", ExitInit(c));
    CASE("do_step_after_error", DoStep(c, 0.0, 1e-3, 1));
    CASE("reset_after_error", Reset(c));
    CASE("enter_init_after_reset", EnterInit(c));
    CASE("exit_init_after_reset", ExitInit(c));
    CASE("set_input", SetReal(c, &vin, 1, &one));
    CASE("do_step", DoStep(c, 0.0, 1e-3, 1));
    fmi2FMUstate good = NULL, s = NULL, stale;
    CASE("get_good_state", GetState(c, &good));
    CASE("set_fixed_parameter_after_init", SetReal(c, &vpar, 1, &one));
    CASE("restore_after_fixed_parameter", SetState(c, good));
    CASE("get_state", GetState(c, &s));
    stale = s;
    CASE("free_state", FreeState(c, &s));
    CASE("set_freed_state", SetState(c, stale));
    CASE("restore_after_freed_state", SetState(c, good));
    CASE("free_freed_state", FreeState(c, &stale));
    CASE("restore_after_free_freed_state", SetState(c, good));
    CASE("set_foreign_state", SetState(c, (fmi2FMUstate)&cb));
    CASE("restore_after_foreign_state", SetState(c, good));
    CASE("set_null_state", SetState(c, NULL));
    CASE("restore_after_null_state", SetState(c, good));
    {
        static const fmi2Byte garbage[] = "certainly not an FMU state";
        fmi2FMUstate d = NULL;
        CASE("deserialize_garbage", DeSerialize(c, garbage, sizeof garbage, &d));
    }
    CASE("do_step_in_error_state", DoStep(c, 1e-3, 1e-3, 1));
    CASE("restore_after_garbage", SetState(c, good));
    CASE("do_step_after_restore", DoStep(c, 1e-3, 1e-3, 1));
    CASE("free_good_state", FreeState(c, &good));
    CASE("terminate", Terminate(c));
    CASE("do_step_after_terminate", DoStep(c, 2e-3, 1e-3, 1));
    FreeInstance(c);
    FreeInstance(c); /* a freed instance: ignored */
    /* a new instance after all that, with the invalid parameter again, freed after the error */
    c = Instantiate("second", fmi2CoSimulation, guid, resource_uri, &cb, 0, 0);
    CASE("second_instance", c == NULL ? 3 : 0);
    if (c == NULL) return 4;
    SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0);
    EnterInit(c);
    SetReal(c, &vpar, 1, &bad);
    CASE("second_exit_init_bad_parameter", ExitInit(c));
    FreeInstance(c);
    c = Instantiate("third", fmi2CoSimulation, guid, resource_uri, &cb, 0, 0);
    SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0);
    EnterInit(c);
    CASE("third_exit_init", ExitInit(c));
    CASE("third_do_step", DoStep(c, 0.0, 1e-3, 1));
    CASE("third_get_real", GetReal(c, &vout, 1, &v));
    FreeInstance(c);
    dlclose(lib);
    return 0;
}
