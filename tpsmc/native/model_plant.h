/* Plant model of the tpsmc native FMUs: the uncertain plant (27) of Zhao,
 * Sun, Li (2013), as plant_models.paper27 with tpsmc.integrate.step_plant.
 *
 * Included by the generated model_config.h after the variable indices
 * (PLANT_*).
 */
#ifndef TPSMC_MODEL_PLANT_H
#define TPSMC_MODEL_PLANT_H

#define PLANT_N_STATES 3

/* Indices of the plant's vector variables among the Reals. */
extern const short PLANT_X[PLANT_N_STATES];
extern const short PLANT_X0[PLANT_N_STATES];

/* The plant's memory: its state at the current communication point. */
typedef struct {
    double x[PLANT_N_STATES];
} ModelMemory;

#endif
