/* The FMI function table of tpsmc's C hosts: the study driver (driver.c) and the
 * test hosts (tests/native_host/).  One list per FMI version of the functions a host
 * calls, a struct of function pointers made from it and the loader that fills it
 * from an FMU's shared library (dlopen, or LoadLibrary on Windows).
 *
 * Include fmi2Functions.h and/or fmi3Functions.h first: the FMI 2.0 part of this
 * header is there when fmi2Functions.h was included, the FMI 3.0 part when
 * fmi3Functions.h was.  The members are named by role (instantiate, do_step,
 * get_state, ...), the same in both versions:
 *
 *     Fmi2Functions fn;
 *     char err[512];
 *     if (fmi2_load(&fn, "controller.so", 0, err, sizeof err) != 0) { ... err ... }
 *     fn.do_step(c, t, h, fmi2True);
 *     fmi_unload(&fn.lib);
 *
 * The required functions of a version must all be exported; the FMU state
 * functions (canGetAndSetFMUstate, canSerializeFMUstate) are looked up too and
 * required only when the host asks for them (need_states).
 */
#ifndef TPSMC_FMI_HOST_H
#define TPSMC_FMI_HOST_H

#include <stdio.h>
#include <string.h>

#ifdef _WIN32
#include <windows.h>
#else
#include <dlfcn.h>
#endif

/* ---- shared libraries -------------------------------------------------- */

/* The library at path, or NULL with the reason in err. */
static inline void *fmi_library_open(const char *path, char *err, size_t len)
{
#ifdef _WIN32
    void *lib = (void *)LoadLibraryA(path);
    if (lib == NULL) {
        snprintf(err, len, "cannot load %s: Windows error %lu", path,
                 (unsigned long)GetLastError());
    }
#else
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        snprintf(err, len, "cannot load %s: %s", path, dlerror());
    }
#endif
    return lib;
}

static inline void *fmi_library_symbol(void *lib, const char *name)
{
#ifdef _WIN32
    return (void *)GetProcAddress((HMODULE)lib, name);
#else
    return dlsym(lib, name);
#endif
}

/* Close *lib (if open) and set it to NULL. */
static inline void fmi_unload(void **lib)
{
    if (*lib != NULL) {
#ifdef _WIN32
        FreeLibrary((HMODULE)*lib);
#else
        dlclose(*lib);
#endif
    }
    *lib = NULL;
}

/* The end of a loader: 0 if nothing is missing, else 1 with the first missing
 * function named in err and the library closed. */
static inline int fmi_load_result(void **lib, const char *missing, char *err, size_t len)
{
    if (missing == NULL) {
        return 0;
    }
    snprintf(err, len, "the library does not export %s", missing);
    fmi_unload(lib);
    return 1;
}

/* One function of a loader: member <- the symbol PREFIX NAME (e.g. fmi2 DoStep); the
 * first one that is absent and counts (need) is kept in missing. */
#define FMI_LOAD_SYMBOL(f, PREFIX, member, NAME, need, missing)                       \
    do {                                                                              \
        (f)->member = (PREFIX##NAME##TYPE *)fmi_library_symbol((f)->lib, #PREFIX #NAME); \
        if ((f)->member == NULL && (need) && (missing) == NULL) {                     \
            (missing) = #PREFIX #NAME;                                                \
        }                                                                             \
    } while (0)

/* ---- FMI 2.0 ------------------------------------------------------------ */

#ifdef fmi2Functions_h

/* X(member, function name without "fmi2") */
#define FMI2_REQUIRED_FUNCTIONS(X)                                                    \
    X(instantiate, Instantiate)                                                       \
    X(free_instance, FreeInstance)                                                    \
    X(setup, SetupExperiment)                                                         \
    X(enter_init, EnterInitializationMode)                                            \
    X(exit_init, ExitInitializationMode)                                              \
    X(terminate, Terminate)                                                           \
    X(reset, Reset)                                                                   \
    X(get_real, GetReal)                                                              \
    X(set_real, SetReal)                                                              \
    X(set_integer, SetInteger)                                                        \
    X(set_boolean, SetBoolean)                                                        \
    X(do_step, DoStep)
#define FMI2_STATE_FUNCTIONS(X)                                                       \
    X(get_state, GetFMUstate)                                                         \
    X(set_state, SetFMUstate)                                                         \
    X(free_state, FreeFMUstate)                                                       \
    X(state_size, SerializedFMUstateSize)                                             \
    X(serialize, SerializeFMUstate)                                                   \
    X(deserialize, DeSerializeFMUstate)

typedef struct {
    void *lib;
#define FMI2_MEMBER(member, NAME) fmi2##NAME##TYPE *member;
    FMI2_REQUIRED_FUNCTIONS(FMI2_MEMBER)
    FMI2_STATE_FUNCTIONS(FMI2_MEMBER)
#undef FMI2_MEMBER
} Fmi2Functions;

/* Load the FMI 2.0 functions of the library at path into f: 0, or 1 with the
 * reason in err (nothing stays loaded). */
static inline int fmi2_load(Fmi2Functions *f, const char *path, int need_states, char *err,
                            size_t len)
{
    const char *missing = NULL;
    memset(f, 0, sizeof *f);
    f->lib = fmi_library_open(path, err, len);
    if (f->lib == NULL) {
        return 1;
    }
#define FMI2_REQUIRED(member, NAME) FMI_LOAD_SYMBOL(f, fmi2, member, NAME, 1, missing);
#define FMI2_STATES(member, NAME) FMI_LOAD_SYMBOL(f, fmi2, member, NAME, need_states, missing);
    FMI2_REQUIRED_FUNCTIONS(FMI2_REQUIRED)
    FMI2_STATE_FUNCTIONS(FMI2_STATES)
#undef FMI2_REQUIRED
#undef FMI2_STATES
    return fmi_load_result(&f->lib, missing, err, len);
}

#endif /* fmi2Functions_h */

/* ---- FMI 3.0 ------------------------------------------------------------ */

#ifdef fmi3Functions_h

#define FMI3_REQUIRED_FUNCTIONS(X)                                                    \
    X(instantiate, InstantiateCoSimulation)                                           \
    X(free_instance, FreeInstance)                                                    \
    X(enter_init, EnterInitializationMode)                                            \
    X(exit_init, ExitInitializationMode)                                              \
    X(terminate, Terminate)                                                           \
    X(reset, Reset)                                                                   \
    X(get_float64, GetFloat64)                                                        \
    X(set_float64, SetFloat64)                                                        \
    X(set_int32, SetInt32)                                                            \
    X(do_step, DoStep)
#define FMI3_STATE_FUNCTIONS(X)                                                       \
    X(get_state, GetFMUState)                                                         \
    X(set_state, SetFMUState)                                                         \
    X(free_state, FreeFMUState)                                                       \
    X(state_size, SerializedFMUStateSize)                                             \
    X(serialize, SerializeFMUState)                                                   \
    X(deserialize, DeserializeFMUState)

typedef struct {
    void *lib;
#define FMI3_MEMBER(member, NAME) fmi3##NAME##TYPE *member;
    FMI3_REQUIRED_FUNCTIONS(FMI3_MEMBER)
    FMI3_STATE_FUNCTIONS(FMI3_MEMBER)
#undef FMI3_MEMBER
} Fmi3Functions;

/* Load the FMI 3.0 functions of the library at path into f (as fmi2_load). */
static inline int fmi3_load(Fmi3Functions *f, const char *path, int need_states, char *err,
                            size_t len)
{
    const char *missing = NULL;
    memset(f, 0, sizeof *f);
    f->lib = fmi_library_open(path, err, len);
    if (f->lib == NULL) {
        return 1;
    }
#define FMI3_REQUIRED(member, NAME) FMI_LOAD_SYMBOL(f, fmi3, member, NAME, 1, missing);
#define FMI3_STATES(member, NAME) FMI_LOAD_SYMBOL(f, fmi3, member, NAME, need_states, missing);
    FMI3_REQUIRED_FUNCTIONS(FMI3_REQUIRED)
    FMI3_STATE_FUNCTIONS(FMI3_STATES)
#undef FMI3_REQUIRED
#undef FMI3_STATES
    return fmi_load_result(&f->lib, missing, err, len);
}

#endif /* fmi3Functions_h */

#endif /* TPSMC_FMI_HOST_H */
