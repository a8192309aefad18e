/* A C host that hands the FMU state functions what a careless or hostile host
 * would: the state of another unit, of another build, of another instance, a
 * freed state, a pointer to zeros, a state whose header it overwrote, and
 * truncated, corrupt or foreign serialized bytes.  Compiled once per FMI version
 * (-DTPSMC_FMI=2 or -DTPSMC_FMI=3) over the function table of fmi_host.h.
 *
 * Usage: states CONTROLLER_LIB CONTROLLER_GUID PLANT_LIB PLANT_GUID OTHER_LIB OTHER_GUID
 *
 * OTHER is a controller of another build (another GUID).  Each unit is
 * instantiated, initialized and stepped once.  For every case the host prints
 * "case NAME: status S" on stdout, after the messages the units logged during the
 * call ("log INSTANCE STATUS: MESSAGE"); last a good round trip (get, serialize,
 * deserialize, set, step) and "survived".  Exit status 0 when the end is reached,
 * 2 when an FMU cannot be loaded or set up.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if TPSMC_FMI == 3
#include "fmi3Functions.h"
#include "fmi_host.h"
typedef Fmi3Functions Functions;
typedef fmi3Instance Instance;
typedef fmi3FMUState State;
typedef fmi3Byte Byte;
#define load_functions fmi3_load
#else
#include "fmi2Functions.h"
#include "fmi_host.h"
typedef Fmi2Functions Functions;
typedef fmi2Component Instance;
typedef fmi2FMUstate State;
typedef fmi2Byte Byte;
#define load_functions fmi2_load
#endif

typedef struct {
    const char *name;
    Functions fn;
    Instance c;
} Unit;

#if TPSMC_FMI == 3
static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message)
{
    (void)category;
    printf("log %s %d: %s\n", (const char *)env, (int)status, message);
}
#else
#include <stdarg.h>
static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    va_list ap;
    (void)env;
    (void)category;
    printf("log %s %d: ", instance, (int)status);
    va_start(ap, message);
    vprintf(message, ap);
    va_end(ap);
    putchar('\n');
}
static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
#endif

static void fail(const Unit *u, const char *what)
{
    fprintf(stderr, "%s: %s failed\n", u->name, what);
    exit(2);
}

/* Load, instantiate, initialize and step the unit once. */
static void open_unit(Unit *u, const char *name, const char *library, const char *guid)
{
    char err[1024];
    u->name = name;
    if (load_functions(&u->fn, library, 1, err, sizeof err) != 0) {
        fprintf(stderr, "%s: %s\n", name, err);
        exit(2);
    }
#if TPSMC_FMI == 3
    u->c = u->fn.instantiate(name, guid, NULL, fmi3False, fmi3False, fmi3False, fmi3False, NULL,
                             0, (fmi3InstanceEnvironment)name, logger, NULL);
    if (u->c == NULL) {
        fail(u, "fmi3InstantiateCoSimulation");
    }
    if (u->fn.enter_init(u->c, fmi3False, 0.0, 0.0, fmi3False, 0.0) != fmi3OK ||
        u->fn.exit_init(u->c) != fmi3OK) {
        fail(u, "initialization");
    }
    {
        fmi3Boolean event, terminate, early;
        fmi3Float64 last;
        if (u->fn.do_step(u->c, 0.0, 1e-3, fmi3True, &event, &terminate, &early, &last) !=
            fmi3OK) {
            fail(u, "fmi3DoStep");
        }
    }
#else
    u->c = u->fn.instantiate(name, fmi2CoSimulation, guid, NULL, &callbacks, fmi2False,
                             fmi2False);
    if (u->c == NULL) {
        fail(u, "fmi2Instantiate");
    }
    if (u->fn.setup(u->c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK ||
        u->fn.enter_init(u->c) != fmi2OK || u->fn.exit_init(u->c) != fmi2OK) {
        fail(u, "initialization");
    }
    if (u->fn.do_step(u->c, 0.0, 1e-3, fmi2True) != fmi2OK) {
        fail(u, "fmi2DoStep");
    }
#endif
}

static int step(Unit *u, double t)
{
#if TPSMC_FMI == 3
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    return (int)u->fn.do_step(u->c, t, 1e-3, fmi3True, &event, &terminate, &early, &last);
#else
    return (int)u->fn.do_step(u->c, t, 1e-3, fmi2True);
#endif
}

static State get_state(Unit *u)
{
    State s = NULL;
    if (u->fn.get_state(u->c, &s) != 0 || s == NULL) {
        fail(u, "the state getter");
    }
    return s;
}

static Byte *serialize(Unit *u, State s, size_t *n)
{
    Byte *bytes;
    if (u->fn.state_size(u->c, s, n) != 0) {
        fail(u, "the serialized state size");
    }
    bytes = (Byte *)calloc(*n + 1, 1);  /* one more: a too long buffer */
    if (bytes == NULL || u->fn.serialize(u->c, s, bytes, *n) != 0) {
        fail(u, "serialization");
    }
    return bytes;
}

static void report(const char *name, int status)
{
    printf("case %s: status %d\n", name, status);
    fflush(stdout);
}

int main(int argc, char **argv)
{
    Unit ctrl, plant, other, twin;
    State cs, ps, os, s, copy, target;
    Byte *cbytes, *pbytes, *obytes, *bad;
    size_t cn, pn, on, k;
    void *zeros;
    int st;
    if (argc != 7) {
        fprintf(stderr, "usage: %s CONTROLLER_LIB GUID PLANT_LIB GUID OTHER_LIB GUID\n", argv[0]);
        return 2;
    }
    open_unit(&ctrl, "controller", argv[1], argv[2]);
    open_unit(&plant, "plant", argv[3], argv[4]);
    open_unit(&other, "other", argv[5], argv[6]);
    open_unit(&twin, "twin", argv[1], argv[2]);  /* a second instance of the controller */
    cs = get_state(&ctrl);
    ps = get_state(&plant);
    os = get_state(&other);
    cbytes = serialize(&ctrl, cs, &cn);
    pbytes = serialize(&plant, ps, &pn);
    obytes = serialize(&other, os, &on);
    zeros = calloc(1, cn);  /* a pointer to zeros, larger than any state */
    if (zeros == NULL) {
        return 2;
    }

    /* handles that are not live states of the instance */
    report("controller state to the plant", plant.fn.set_state(plant.c, cs));
    report("state of another build", ctrl.fn.set_state(ctrl.c, os));
    report("state of another instance", twin.fn.set_state(twin.c, cs));
    report("pointer to zeros", ctrl.fn.set_state(ctrl.c, (State)zeros));
    target = (State)zeros;
    st = ctrl.fn.get_state(ctrl.c, &target);
    report("get into a pointer to zeros", st == 0 || target != (State)zeros ? -1 : st);
    report("size of the plant's state", ctrl.fn.state_size(ctrl.c, ps, &k));
    bad = (Byte *)calloc(pn, 1);
    report("serialize the plant's state", ctrl.fn.serialize(ctrl.c, ps, bad, pn));
    copy = ps;
    report("free the plant's state", ctrl.fn.free_state(ctrl.c, &copy));
    report("the plant's state still works", plant.fn.set_state(plant.c, ps));

    /* freed and overwritten handles */
    s = get_state(&ctrl);
    copy = s;
    report("free", ctrl.fn.free_state(ctrl.c, &s));
    report("free again", ctrl.fn.free_state(ctrl.c, &copy));
    report("set after free", ctrl.fn.set_state(ctrl.c, copy));
    s = get_state(&ctrl);
    memset(s, 0, 4);
    report("overwritten magic number", ctrl.fn.set_state(ctrl.c, s));
    report("free an overwritten state", ctrl.fn.free_state(ctrl.c, &s));
    s = get_state(&ctrl);
    memcpy(s, os, 48);  /* the header of another build's state */
    report("header of another build", ctrl.fn.set_state(ctrl.c, s));
    report("serialize an overwritten state", ctrl.fn.serialize(ctrl.c, s, bad, pn));
    ctrl.fn.free_state(ctrl.c, &s);

    /* serialized bytes */
    s = NULL;
    report("truncated bytes", ctrl.fn.deserialize(ctrl.c, cbytes, cn - 1, &s));
    report("one byte too many", ctrl.fn.deserialize(ctrl.c, cbytes, cn + 1, &s));
    cbytes[cn - 1] ^= 0x40;
    report("a corrupt byte", ctrl.fn.deserialize(ctrl.c, cbytes, cn, &s));
    cbytes[cn - 1] ^= 0x40;
    report("the plant's bytes", ctrl.fn.deserialize(ctrl.c, pbytes, pn, &s));
    report("another build's bytes", ctrl.fn.deserialize(ctrl.c, obytes, on, &s));
    report("zero bytes", ctrl.fn.deserialize(ctrl.c, (const Byte *)zeros, cn, &s));
    target = (State)zeros;
    report("deserialize into a pointer to zeros", ctrl.fn.deserialize(ctrl.c, cbytes, cn, &target));
    report("no state was made", s == NULL && target == (State)zeros ? 0 : -1);

    /* what is right still works */
    report("deserialize", ctrl.fn.deserialize(ctrl.c, cbytes, cn, &s));
    report("deserialize into it again", ctrl.fn.deserialize(ctrl.c, cbytes, cn, &s));
    report("set", ctrl.fn.set_state(ctrl.c, s));
    report("get into it", ctrl.fn.get_state(ctrl.c, &s));
    report("step", step(&ctrl, 1e-3));
    report("free the deserialized state", ctrl.fn.free_state(ctrl.c, &s));
    report("free the controller's state", ctrl.fn.free_state(ctrl.c, &cs));
    report("free NULL", ctrl.fn.free_state(ctrl.c, &cs));

    free(zeros);
    free(bad);
    free(cbytes);
    free(pbytes);
    free(obytes);
    /* ps and os are freed with their instances */
    ctrl.fn.free_instance(ctrl.c);
    twin.fn.free_instance(twin.c);
    plant.fn.free_instance(plant.c);
    other.fn.free_instance(other.c);
    fmi_unload(&ctrl.fn.lib);
    fmi_unload(&twin.fn.lib);
    fmi_unload(&plant.fn.lib);
    fmi_unload(&other.fn.lib);
    printf("survived\n");
    return 0;
}
