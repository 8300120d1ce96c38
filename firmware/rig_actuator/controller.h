/* controller.h: closed-loop position control of the actuator, its safety logic and its states.
 *
 * controller_step() runs once per control period (1 ms): it reads the pot, advances a trapezoidal setpoint
 * ramp toward the target (never beyond a soft limit), runs PID on position, and watches for stall, limit,
 * sensor and host-watchdog faults. Commands return a RIG_STATUS_* code (rig_protocol.h).
 */
#ifndef RIG_CONTROLLER_H
#define RIG_CONTROLLER_H

#include <stdint.h>
#include "hal.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct rig_controller {
    const rig_hal_t *hal;
    /* configuration */
    int32_t min_um, max_um;
    uint32_t max_speed_um_s;
    float kp, ki, kd;
    uint16_t watchdog_ms;
    /* published state (telemetry) */
    uint8_t state, faults;
    int32_t position_um, target_um;
    uint16_t adc_x16;
    int16_t output;
    /* motion profile */
    float setpoint_um, velocity_um_s, cruise_um_s;
    /* PID */
    float integral, prev_position_um, rate_um_s;
    /* timers (ms, from hal->millis) */
    uint32_t now_ms, last_host_ms, stall_since_ms;
    int32_t stall_ref_um;
    uint8_t stall_timing;
    uint16_t inpos_ms;
} rig_controller_t;

void controller_init(rig_controller_t *c, const rig_hal_t *hal);
/* One control period. Returns the RIG_EVENT_* that happened in it, or 0. */
uint8_t controller_step(rig_controller_t *c);

/* Any valid host frame: feeds the watchdog. */
void controller_host_alive(rig_controller_t *c);

uint8_t controller_move(rig_controller_t *c, int32_t target_um, uint32_t speed_um_s);
uint8_t controller_home(rig_controller_t *c);
uint8_t controller_stop(rig_controller_t *c);
uint8_t controller_estop(rig_controller_t *c);
uint8_t controller_clear_fault(rig_controller_t *c);
uint8_t controller_set_limits(rig_controller_t *c, int32_t min_um, int32_t max_um, uint32_t max_speed_um_s);
uint8_t controller_set_gains(rig_controller_t *c, float kp, float ki, float kd);
uint8_t controller_set_watchdog(rig_controller_t *c, uint16_t timeout_ms);

/* Pot reading (1/16 ADC counts) to micrometres along the stroke, from the rig_config.h calibration. */
int32_t controller_x16_to_um(uint16_t x16);

#ifdef __cplusplus
}
#endif

#endif
