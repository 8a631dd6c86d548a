/* A minimal native FMI 2.0 co-simulation host: no Python of its own.
 *
 * usage: fmi_host BINARY.so MODEL_IDENTIFIER GUID RESOURCE_URI STEPS STEP_SIZE [VR ...]
 *
 * dlopens the FMU binary (RTLD_LOCAL, nothing preloaded), then runs fmi2Instantiate,
 * fmi2SetupExperiment, fmi2EnterInitializationMode, fmi2ExitInitializationMode, STEPS x
 * fmi2DoStep, fmi2GetReal of the value references VR (at most 16), fmi2Terminate and
 * fmi2FreeInstance. Prints "ok <values>" and exits 0 when every call returns fmi2OK.
 *
 * It leaves with _exit(), skipping the process's exit-time library destructors: there,
 * pythonfmu's binary finalizes its embedded interpreter on a thread of its own while numpy's
 * bundled libgfortran runs its destructor on the main thread, and the two race ("free():
 * corrupted unsorted chunks", at random, after every FMI call has returned). A host that
 * unloads FMUs only at process exit needs the same; see docs/fmus.md. Function names carry no prefix (FMI 2.0 binaries export the
 * plain fmi2 names).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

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

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    (void)category;
    fprintf(stderr, "[%s status %d] %s\n", name, (int)status, message);
}

#define LOAD(type, name)                                                                      \
    type name = (type)dlsym(lib, #name);                                                      \
    if (!name) {                                                                              \
        fprintf(stderr, "missing symbol %s\n", #name);                                        \
        return 3;                                                                             \
    }

#define CHECK(call)                                                                           \
    do {                                                                                      \
        fmi2Status s_ = (call);                                                               \
        if (s_ != fmi2OK) {                                                                   \
            fprintf(stderr, "%s returned %d\n", #call, (int)s_);                              \
            return 4;                                                                         \
        }                                                                                     \
    } while (0)

typedef fmi2Component (*Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                     const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef fmi2Status (*SetupExperiment)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real,
                                      fmi2Boolean, fmi2Real);
typedef fmi2Status (*Simple)(fmi2Component);
typedef fmi2Status (*DoStep)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
typedef fmi2Status (*GetReal)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef void (*FreeInstance)(fmi2Component);

int main(int argc, char **argv) {
    if (argc < 7 || argc > 7 + 16) {
        fprintf(stderr, "usage: %s BINARY MODEL GUID RESOURCE_URI STEPS STEP_SIZE [VR ...]\n",
                argv[0]);
        return 2;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return 3;
    }
    LOAD(Instantiate, fmi2Instantiate);
    LOAD(SetupExperiment, fmi2SetupExperiment);
    LOAD(Simple, fmi2EnterInitializationMode);
    LOAD(Simple, fmi2ExitInitializationMode);
    LOAD(DoStep, fmi2DoStep);
    LOAD(GetReal, fmi2GetReal);
    LOAD(Simple, fmi2Terminate);
    LOAD(FreeInstance, fmi2FreeInstance);

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate(argv[2], fmi2CoSimulation, argv[3], argv[4], &callbacks, 0, 1);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        return 4;
    }
    int steps = atoi(argv[5]);
    double h = atof(argv[6]);
    CHECK(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0));
    CHECK(fmi2EnterInitializationMode(c));
    CHECK(fmi2ExitInitializationMode(c));
    for (int k = 0; k < steps; k++) CHECK(fmi2DoStep(c, k * h, h, 1));
    size_t n = (size_t)(argc - 7);
    fmi2ValueReference vr[16];
    fmi2Real values[16];
    for (size_t i = 0; i < n; i++) vr[i] = (fmi2ValueReference)strtoul(argv[7 + i], NULL, 10);
    if (n) CHECK(fmi2GetReal(c, vr, n, values));
    CHECK(fmi2Terminate(c));
    fmi2FreeInstance(c);
    printf("ok");
    for (size_t i = 0; i < n; i++) printf(" %.17g", values[i]);
    printf("\n");
    fflush(stdout);
    fflush(stderr);
    _exit(0);
}
