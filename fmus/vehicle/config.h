/* config.h -- vehicle FMU: identifier, token and the model's private state (plain old data). */
#ifndef VEHICLE_CONFIG_H
#define VEHICLE_CONFIG_H

#define MODEL_IDENTIFIER vehicle
#define INSTANTIATION_TOKEN "{2c059de2-c899-4892-8496-cac2eff36696}"

/* Continuous states, in this order (see readme.md):
 *   vx, vy [m/s], r [rad/s]            chassis velocity at the CoG (road-plane body axes), yaw rate
 *   psi [rad], X, Y [m]                heading and inertial position
 *   wf, wr [rad/s]                     front / rear wheel spin speed (one lumped wheel per axle)
 *   phi, phid, theta, thetad           sprung-mass roll and pitch relative to the chassis, rates
 *   zh, zhd                            sprung-mass heave from static equilibrium (down), rate
 *   fxl [m/s^2]                        lagged longitudinal specific force driving the load transfer */
enum {
    X_VX, X_VY, X_R, X_PSI, X_X, X_Y, X_WF, X_WR,
    X_PHI, X_PHID, X_THETA, X_THETAD, X_ZH, X_ZHD, X_FXL,
    X_N
};

typedef struct {
    double x[X_N];
    /* Derived once at initialisation from the tyre parameters: peak slips of the pure-slip
     * magic-formula curves (used to normalise combined slip). */
    double kappa_peak;
    double alpha_peak_front;
    double alpha_peak_rear;
} Internal;

#endif /* VEHICLE_CONFIG_H */
