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

int main(int argc, char **argv)
{
    int repeat = 1;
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
