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

/* The table of a function list (rows X(PREFIX, REQUIRED, member, NAME)): the struct
 * TYPE of its function pointers and its loader PREFIX_load(f, path, need_states, err,
 * len), 0 or 1 with the reason in err (nothing stays loaded).  REQUIRED 0 marks the
 * FMU state functions, looked up always and required only with need_states. */
#define FMI_MEMBER(PREFIX, REQUIRED, member, NAME) PREFIX##NAME##TYPE *member;
#define FMI_LOAD(PREFIX, REQUIRED, member, NAME)                                      \
    FMI_LOAD_SYMBOL(f, PREFIX, member, NAME, (REQUIRED) || need_states, missing);
#define FMI_DEFINE_TABLE(PREFIX, TYPE, LIST)                                          \
    typedef struct {                                                                  \
        void *lib;                                                                    \
        LIST(FMI_MEMBER)                                                              \
    } TYPE;                                                                           \
    static inline int PREFIX##_load(TYPE *f, const char *path, int need_states,       \
                                    char *err, size_t len)                            \
    {                                                                                 \
        const char *missing = NULL;                                                   \
        memset(f, 0, sizeof *f);                                                      \
        f->lib = fmi_library_open(path, err, len);                                    \
        if (f->lib == NULL) {                                                         \
            return 1;                                                                 \
        }                                                                             \
        LIST(FMI_LOAD)                                                                \
        return fmi_load_result(&f->lib, missing, err, len);                           \
    }

/* ---- FMI 2.0: Fmi2Functions, fmi2_load ------------------------------------ */

#ifdef fmi2Functions_h
#define FMI2_FUNCTIONS(X)                                                             \
    X(fmi2, 1, instantiate, Instantiate)                                              \
    X(fmi2, 1, free_instance, FreeInstance)                                           \
    X(fmi2, 1, setup, SetupExperiment)                                                \
    X(fmi2, 1, enter_init, EnterInitializationMode)                                   \
    X(fmi2, 1, exit_init, ExitInitializationMode)                                     \
    X(fmi2, 1, terminate, Terminate)                                                  \
    X(fmi2, 1, reset, Reset)                                                          \
    X(fmi2, 1, get_real, GetReal)                                                     \
    X(fmi2, 1, set_real, SetReal)                                                     \
    X(fmi2, 1, set_integer, SetInteger)                                               \
    X(fmi2, 1, set_boolean, SetBoolean)                                               \
    X(fmi2, 1, do_step, DoStep)                                                       \
    X(fmi2, 0, get_state, GetFMUstate)                                                \
    X(fmi2, 0, set_state, SetFMUstate)                                                \
    X(fmi2, 0, free_state, FreeFMUstate)                                              \
    X(fmi2, 0, state_size, SerializedFMUstateSize)                                    \
    X(fmi2, 0, serialize, SerializeFMUstate)                                          \
    X(fmi2, 0, deserialize, DeSerializeFMUstate)
FMI_DEFINE_TABLE(fmi2, Fmi2Functions, FMI2_FUNCTIONS)
#endif

/* ---- FMI 3.0: Fmi3Functions, fmi3_load ------------------------------------ */

#ifdef fmi3Functions_h
#define FMI3_FUNCTIONS(X)                                                             \
    X(fmi3, 1, instantiate, InstantiateCoSimulation)                                  \
    X(fmi3, 1, free_instance, FreeInstance)                                           \
    X(fmi3, 1, enter_init, EnterInitializationMode)                                   \
    X(fmi3, 1, exit_init, ExitInitializationMode)                                     \
    X(fmi3, 1, terminate, Terminate)                                                  \
    X(fmi3, 1, reset, Reset)                                                          \
    X(fmi3, 1, get_float64, GetFloat64)                                               \
    X(fmi3, 1, set_float64, SetFloat64)                                               \
    X(fmi3, 1, set_int32, SetInt32)                                                   \
    X(fmi3, 1, do_step, DoStep)                                                       \
    X(fmi3, 0, get_state, GetFMUState)                                                \
    X(fmi3, 0, set_state, SetFMUState)                                                \
    X(fmi3, 0, free_state, FreeFMUState)                                              \
    X(fmi3, 0, state_size, SerializedFMUStateSize)                                    \
    X(fmi3, 0, serialize, SerializeFMUState)                                          \
    X(fmi3, 0, deserialize, DeserializeFMUState)
FMI_DEFINE_TABLE(fmi3, Fmi3Functions, FMI3_FUNCTIONS)
#endif

#endif /* TPSMC_FMI_HOST_H */
