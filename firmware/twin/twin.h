/* twin.h: the in-process twin's C API (librig_twin.so, loaded by rig/sim/_firmware_twin.py with ctypes).
 *
 * The firmware's own logic (protocol.c, controller.c, calibration.c, sync_led.c, cobs.c) compiled for the host
 * behind a host HAL (host_hal.c) that closes the loop through the shared plant (firmware/sim/plant.c). The twin has
 * no clock of its own: it is stepped 1 ms at a time, as the sketch's loop runs (rig_actuator.ino): each millisecond
 * the plant runs (10 steps of 100 us, an ADC conversion every 104 us as the free-running ADC of the Uno), then
 * protocol_poll (received bytes), controller_step (+ protocol_send_event), protocol_tick (telemetry, sync LED).
 */
#ifndef RIG_TWIN_H
#define RIG_TWIN_H

#include <stddef.h>
#include <stdint.h>
#include "../sim/plant.h"

typedef struct rig_twin rig_twin_t;

/* The truth the twin exposes (a snapshot; the firmware's published state and the plant's). */
typedef struct twin_truth {
    double rod_mm, motor_mm, speed_mm_s;
    uint32_t now_ms, last_host_ms;
    int32_t position_um, target_um, min_um, max_um;
    uint32_t max_speed_um_s;
    int16_t output;
    uint16_t adc_x16, watchdog_ms, telemetry_ms;
    uint8_t state, faults, enable, led, cal_count, sensor_open;
    uint16_t frames_ok, duplicates, bad_crc, bad_cobs, too_short, too_long;
    float kp, ki, kd;
} twin_truth_t;

/* A new twin: plant at start_mm, EEPROM erased, the firmware booted at device time 0 (EVENT BOOT queued). */
rig_twin_t *twin_create(const plant_params_t *params, double start_mm);
void twin_destroy(rig_twin_t *t);
/* An AVR reset: the firmware boots again (device time 0), the plant and the EEPROM keep their state. */
void twin_reset(rig_twin_t *t);
/* Bytes from the host into the UART's receive queue; returns how many were taken. */
size_t twin_feed(rig_twin_t *t, const uint8_t *data, size_t len);
/* Let the firmware's loop run once without time passing (it reads what was fed). */
void twin_poll(rig_twin_t *t);
/* Run n milliseconds; returns the device time (ms) after them. */
uint32_t twin_step(rig_twin_t *t, uint32_t n_ms);
/* Take up to cap bytes the device sent, each with the device ms it was written at; returns the count. */
size_t twin_take(rig_twin_t *t, uint8_t *bytes, uint32_t *ms, size_t cap);
/* Take up to cap sync-LED (D8) pin edges: device ms and level; returns the count. */
size_t twin_take_led(rig_twin_t *t, uint32_t *ms, uint8_t *level, size_t cap);
void twin_truth(const rig_twin_t *t, twin_truth_t *out);
/* The rod (mm) ms_after milliseconds past now_ms: the twin is stepped a millisecond at a time, a camera exposes
 * between its steps (0..1: extrapolated from the last millisecond's motion); negative, up to 254 ms back: between
 * the ticks around it (a camera thread that reached its exposure late). */
double twin_rod_at(const rig_twin_t *t, double ms_after);
/* The calibration table in use (x16[], um[] of RIG_CAL_MAX_POINTS); returns its count (0: the default). */
uint8_t twin_calibration(const rig_twin_t *t, uint16_t *x16, uint16_t *um);
/* The calibration the EEPROM holds (what survives a reset); returns its count. */
uint8_t twin_eeprom_calibration(rig_twin_t *t, uint16_t *x16, uint16_t *um);
/* Fault injection: the pot's wiper disconnected (1) or reconnected (0). */
void twin_set_sensor_open(rig_twin_t *t, int open);
/* The bring-up table with a perfect reference (plant_bringup_table): RIG_CAL_MAX_POINTS x16[] and um[]. */
void twin_bringup_table(const rig_twin_t *t, uint16_t *x16, uint16_t *um);
/* sizeof(twin_truth_t) and sizeof(plant_params_t), so the Python side can check its struct layouts. */
size_t twin_sizeof_truth(void);
size_t twin_sizeof_params(void);

#endif
