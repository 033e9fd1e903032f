/*
 * The smallest FMI 2.0 co-simulation master: the reference of benchmarks/c_fmu_overhead.py.
 *
 * Usage: c_fmu_loop <unpacked-fmu-dir> <modelIdentifier> <guid> <steps> <stepSize>
 *                   <out.csv> <name>=<vr> <name>=<vr>
 *
 * dlopens <dir>/binaries/linux64/<modelIdentifier>.so, instantiates, initializes, then
 * for n = 0 .. steps: reads the two Real variables with one fmi2GetReal each, writes a
 * CSV row "t,a,b" ("%.17g": round trip) and, before the last row, calls
 * fmi2DoStep(t0 + n h, t0 + (n + 1) h - (t0 + n h)): each step ends on the next grid
 * point, the last exactly on stop = t0 + steps h (as the master's, and fmusim's). Nothing else: no logging of calls, no checks beyond the status of each call. Written for this project (like tests/native/chost.c).
 *
 * Exit codes: 0 success, 2 usage, 3 dlopen/dlsym failure, 4 an FMI call failed, 5 I/O.
 */
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;

typedef struct {
    void (*logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

static void quiet_logger(void *env, const char *name, fmi2Status status, const char *category,
                         const char *message, ...)
{
    (void)env; (void)name; (void)category;
    if (status > fmi2Warning) fprintf(stderr, "fmu: %s\n", message ? message : "");
}

static void *sym(void *lib, const char *name)
{
    void *p = dlsym(lib, name);
    if (p == NULL) {
        fprintf(stderr, "c_fmu_loop: missing symbol %s\n", name);
        exit(3);
    }
    return p;
}

#define CHECK(call)                                                            \
    do {                                                                       \
        fmi2Status st_ = (call);                                               \
        if (st_ > fmi2Warning) {                                               \
            fprintf(stderr, "c_fmu_loop: %s returned status %d\n", #call, st_); \
            return 4;                                                          \
        }                                                                      \
    } while (0)

int main(int argc, char **argv)
{
    if (argc != 9) {
        fprintf(stderr, "usage: c_fmu_loop <dir> <modelIdentifier> <guid> <steps> <stepSize> <out.csv> <name>=<vr> <name>=<vr>\n");
        return 2;
    }
    const char *dir = argv[1], *id = argv[2], *guid = argv[3];
    long steps = atol(argv[4]);
    double h = atof(argv[5]), t0 = 0.0, stop = t0 + steps * h;
    char *names[2];
    fmi2ValueReference vr[2];
    for (int i = 0; i < 2; i++) {
        names[i] = argv[7 + i];
        char *eq = strchr(names[i], '=');
        if (!eq) return 2;
        *eq = '\0';
        vr[i] = (fmi2ValueReference)strtoul(eq + 1, NULL, 10);
    }
    char path[4096], uri[4200];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, id);
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "c_fmu_loop: %s\n", dlerror());
        return 3;
    }
    fmi2Component (*instantiate)(const char *, int, const char *, const char *, const fmi2CallbackFunctions *, int, int) =
        sym(lib, "fmi2Instantiate");
    fmi2Status (*setup)(fmi2Component, int, double, double, int, double) = sym(lib, "fmi2SetupExperiment");
    fmi2Status (*enter)(fmi2Component) = sym(lib, "fmi2EnterInitializationMode");
    fmi2Status (*exit_init)(fmi2Component) = sym(lib, "fmi2ExitInitializationMode");
    fmi2Status (*get_real)(fmi2Component, const fmi2ValueReference *, size_t, double *) = sym(lib, "fmi2GetReal");
    fmi2Status (*do_step)(fmi2Component, double, double, int) = sym(lib, "fmi2DoStep");
    fmi2Status (*terminate)(fmi2Component) = sym(lib, "fmi2Terminate");
    void (*free_instance)(fmi2Component) = sym(lib, "fmi2FreeInstance");

    fmi2CallbackFunctions callbacks = {quiet_logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("vdp", 1, guid, uri, &callbacks, 0, 0);
    if (!c) {
        fprintf(stderr, "c_fmu_loop: fmi2Instantiate returned NULL\n");
        return 4;
    }
    CHECK(setup(c, 0, 0.0, t0, 1, stop));
    CHECK(enter(c));
    CHECK(exit_init(c));
    FILE *out = fopen(argv[6], "w");
    if (!out) return 5;
    fprintf(out, "\"time\",\"%s\",\"%s\"\n", names[0], names[1]);
    for (long n = 0;; n++) {
        double t = t0 + n * h, a, b;
        CHECK(get_real(c, &vr[0], 1, &a));
        CHECK(get_real(c, &vr[1], 1, &b));
        fprintf(out, "%.17g,%.17g,%.17g\n", n == steps ? stop : t, a, b);
        if (n == steps) break;
        double step = (t0 + (n + 1) * h) - t; /* to the next grid point, as the master steps */
        if (n == steps - 1) { /* the last step ends exactly on stop */
            step = stop - t;
            if (t + step > stop) step = nextafter(step, 0.0);
        }
        CHECK(do_step(c, t, step, 1));
    }
    if (fclose(out) != 0) return 5;
    CHECK(terminate(c));
    free_instance(c);
    dlclose(lib);
    return 0;
}
