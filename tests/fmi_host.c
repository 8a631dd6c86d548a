/* A minimal native FMI 2.0 co-simulation host: no Python of its own.
 *
 * usage: fmi_host STEPS STEP_SIZE ORDER LEAVE INSTANCE...
 *   INSTANCE = BINARY MODEL_IDENTIFIER GUID RESOURCE_URI VRS (five arguments; at most 8)
 *   VRS      = value references to read, comma-separated, or "-" for none (at most 16)
 *   ORDER    = forward | reverse: the order of the fmi2FreeInstance calls
 *   LEAVE    = return (from main) | exit (exit(0)) | unload (dlclose every library, then return)
 *              | atexit (return; the instances are freed by an exit handler registered before
 *              any FMU is loaded, as a C++ host's static destructors would free them)
 *
 * dlopens each instance's binary (RTLD_LOCAL, nothing preloaded; the same binary twice gives
 * two instances of one FMU), instantiates every instance, then runs fmi2SetupExperiment,
 * fmi2EnterInitializationMode and fmi2ExitInitializationMode on each, STEPS x fmi2DoStep on
 * each in turn, fmi2GetReal, fmi2Terminate, and fmi2FreeInstance in ORDER. Prints one line
 * "ok <values>" per instance (in instantiation order) and leaves the process normally, as
 * LEAVE says, so that every exit handler and library destructor runs: exit status 0 when every
 * call returned fmi2OK and the process exited cleanly. FMI 2.0 binaries export the plain fmi2
 * names (no prefix).
 */
#include <dlfcn.h>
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

typedef fmi2Component (*Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                     const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef fmi2Status (*SetupExperiment)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real,
                                      fmi2Boolean, fmi2Real);
typedef fmi2Status (*Simple)(fmi2Component);
typedef fmi2Status (*DoStep)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
typedef fmi2Status (*GetReal)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef void (*FreeInstance)(fmi2Component);

#define MAX_INSTANCES 8
#define MAX_VRS 16

typedef struct {
    void *lib;
    Instantiate instantiate;
    SetupExperiment setupExperiment;
    Simple enterInitializationMode, exitInitializationMode, terminate;
    DoStep doStep;
    GetReal getReal;
    FreeInstance freeInstance;
    fmi2Component c;
    fmi2ValueReference vr[MAX_VRS];
    fmi2Real values[MAX_VRS];
    size_t nvr;
} Instance;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    (void)category;
    fprintf(stderr, "[%s status %d] %s\n", name, (int)status, message);
}

static void *symbol(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) fprintf(stderr, "missing symbol %s\n", name);
    return f;
}

/* Loads the binary and its FMI functions into `in`; 0 on success. */
static int load(Instance *in, const char *binary) {
    in->lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    if (!in->lib) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return 3;
    }
    if (!(in->instantiate = (Instantiate)symbol(in->lib, "fmi2Instantiate")) ||
        !(in->setupExperiment = (SetupExperiment)symbol(in->lib, "fmi2SetupExperiment")) ||
        !(in->enterInitializationMode = (Simple)symbol(in->lib, "fmi2EnterInitializationMode")) ||
        !(in->exitInitializationMode = (Simple)symbol(in->lib, "fmi2ExitInitializationMode")) ||
        !(in->doStep = (DoStep)symbol(in->lib, "fmi2DoStep")) ||
        !(in->getReal = (GetReal)symbol(in->lib, "fmi2GetReal")) ||
        !(in->terminate = (Simple)symbol(in->lib, "fmi2Terminate")) ||
        !(in->freeInstance = (FreeInstance)symbol(in->lib, "fmi2FreeInstance")))
        return 3;
    return 0;
}

/* Parses "-" or "1,2,3" into `in`; 0 on success. */
static int parse_vrs(Instance *in, const char *text) {
    in->nvr = 0;
    if (strcmp(text, "-") == 0) return 0;
    const char *p = text;
    while (*p) {
        char *end;
        unsigned long v = strtoul(p, &end, 10);
        if (end == p || in->nvr == MAX_VRS || (*end && *end != ',')) {
            fprintf(stderr, "bad value references: %s\n", text);
            return 2;
        }
        in->vr[in->nvr++] = (fmi2ValueReference)v;
        p = *end ? end + 1 : end;
    }
    return 0;
}

static Instance in[MAX_INSTANCES];
static int n_instances, reverse_order;

/* fmi2FreeInstance on every instance made, in the order asked for. */
static void free_instances(void) {
    for (int j = 0; j < n_instances; j++) {
        Instance *x = &in[reverse_order ? n_instances - 1 - j : j];
        if (x->c) x->freeInstance(x->c);
        x->c = NULL;
    }
}

#define CHECK(call)                                                                           \
    do {                                                                                      \
        fmi2Status s_ = (call);                                                               \
        if (s_ != fmi2OK) {                                                                   \
            fprintf(stderr, "%s returned %d\n", #call, (int)s_);                              \
            return 4;                                                                         \
        }                                                                                     \
    } while (0)

int main(int argc, char **argv) {
    int n = (argc - 5) / 5;
    if (argc < 10 || (argc - 5) % 5 != 0 || n > MAX_INSTANCES) {
        fprintf(stderr,
                "usage: %s STEPS STEP_SIZE forward|reverse return|exit|unload|atexit "
                "(BINARY MODEL GUID RESOURCE_URI VRS)...\n",
                argv[0]);
        return 2;
    }
    int steps = atoi(argv[1]);
    double h = atof(argv[2]);
    int reverse = strcmp(argv[3], "reverse") == 0;
    const char *leave = argv[4];
    if ((!reverse && strcmp(argv[3], "forward") != 0) ||
        (strcmp(leave, "return") && strcmp(leave, "exit") && strcmp(leave, "unload") &&
         strcmp(leave, "atexit"))) {
        fprintf(stderr, "bad ORDER %s or LEAVE %s\n", argv[3], leave);
        return 2;
    }
    reverse_order = reverse;
    if (strcmp(leave, "atexit") == 0) atexit(free_instances);
    static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    for (int i = 0; i < n; i++) {
        char **a = argv + 5 + 5 * i;
        int rc = load(&in[i], a[0]);
        if (!rc) rc = parse_vrs(&in[i], a[4]);
        if (rc) return rc;
        char name[32];
        snprintf(name, sizeof name, "instance%d", i);
        in[i].c = in[i].instantiate(name, fmi2CoSimulation, a[2], a[3], &callbacks, 0, 1);
        n_instances = i + 1;
        if (!in[i].c) {
            fprintf(stderr, "fmi2Instantiate of %s failed\n", a[1]);
            return 4;
        }
    }
    for (int i = 0; i < n; i++) {
        CHECK(in[i].setupExperiment(in[i].c, 0, 0.0, 0.0, 0, 0.0));
        CHECK(in[i].enterInitializationMode(in[i].c));
        CHECK(in[i].exitInitializationMode(in[i].c));
    }
    for (int k = 0; k < steps; k++)
        for (int i = 0; i < n; i++) CHECK(in[i].doStep(in[i].c, k * h, h, 1));
    for (int i = 0; i < n; i++) {
        if (in[i].nvr) CHECK(in[i].getReal(in[i].c, in[i].vr, in[i].nvr, in[i].values));
        CHECK(in[i].terminate(in[i].c));
    }
    if (strcmp(leave, "atexit") != 0) free_instances();
    for (int i = 0; i < n; i++) {
        printf("ok");
        for (size_t v = 0; v < in[i].nvr; v++) printf(" %.17g", in[i].values[v]);
        printf("\n");
    }
    fflush(stdout);
    if (strcmp(leave, "exit") == 0) exit(0);
    if (strcmp(leave, "unload") == 0) {
        for (int i = 0; i < n; i++)
            if (dlclose(in[i].lib)) fprintf(stderr, "dlclose failed: %s\n", dlerror());
    }
    return 0;
}
