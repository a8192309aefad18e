/* Plant model of the tpsmc native FMUs: any plant of a plant file, integrated as
 * tpsmc.runtime.integrate.step_plant does (RK4 substeps, the SplitMix64 disturbance of
 * plant_models.disturbance).
 *
 * Included by the generated model_config.h after the sizes (PLANT_N_STATES,
 * PLANT_N_INPUTS, PLANT_N_PARAMS) and the variable indices (PLANT_*).  The quantities of
 * the input channels (u, w and the disturbance settings) are arrays of PLANT_N_INPUTS (one
 * input: each holds the index of the scalar variable).
 */
#ifndef TPSMC_MODEL_PLANT_H
#define TPSMC_MODEL_PLANT_H

/* Indices of the plant's vector variables among the Reals (generated). */
extern const short PLANT_X[PLANT_N_STATES];
extern const short PLANT_X0[PLANT_N_STATES];
extern const short PLANT_PARAM[PLANT_N_PARAMS_ALLOC];     /* the plant file's parameters */
extern const short PLANT_U[PLANT_N_INPUTS];
extern const short PLANT_W[PLANT_N_INPUTS];
extern const short PLANT_W_OFFSET[PLANT_N_INPUTS];
extern const short PLANT_W_AMPLITUDE[PLANT_N_INPUTS];
extern const short PLANT_W_HOLD[PLANT_N_INPUTS];
extern const short PLANT_W_SEED[PLANT_N_INPUTS];             /* among the Integers */

/* The plant file's parameters: names and allowed ranges (generated). */
extern const char *const PLANT_PARAM_NAME[PLANT_N_PARAMS_ALLOC];
extern const double PLANT_PARAM_MIN[PLANT_N_PARAMS_ALLOC];
extern const double PLANT_PARAM_MAX[PLANT_N_PARAMS_ALLOC];
extern const unsigned char PLANT_PARAM_HAS_MIN[PLANT_N_PARAMS_ALLOC];
extern const unsigned char PLANT_PARAM_HAS_MAX[PLANT_N_PARAMS_ALLOC];

/* dx/dt = f(t, x, u, w, prm), generated from the plant file's [equations] in their
 * operation order (prm: the parameters in declaration order). */
void plant_rhs(double t, const double *x, const double *u, const double *w, const double *prm,
               double *dx);

/* The derivatives der(x[1..n]) among the Reals (generated): Model Exchange. */
extern const short PLANT_DX[PLANT_N_STATES];

/* The plant's memory: its state at the current communication point (Model Exchange:
 * the continuous states at the current time) and, through Model Exchange, the
 * disturbance in effect, a discrete state updated in Event Mode. */
typedef struct {
    double x[PLANT_N_STATES];
    double me_w[PLANT_N_INPUTS];      /* the disturbance w of each channel's interval */
    double me_index[PLANT_N_INPUTS];  /* floor(t / w_hold) of that interval, per channel */
    int me_w_valid;         /* me_w is the one of the current parameters */
} ModelMemory;

/* What an instance keeps across Reset, not part of its state: nothing for the plant. */
typedef struct {
    int unused;
} ModelCache;

/* Model Exchange (the generated model_config.h defines TPSMC_MODEL_EXCHANGE): the
 * continuous states are x. */
#define MODEL_N_CONTINUOUS PLANT_N_STATES

#endif
