/*
 * Board hardware: time base + software PWM on Timer1, round-robin ADC,
 * valve pins. Pin map (Arduino Mega 2560):
 *   valve finger 1: D2 = PE4, finger 2: D3 = PE5, finger 3: D4 = PG5
 *   ADC: flex A0..A2, FSR A3..A5, pressure A6..A8 (fingers 1..3)
 */
#ifndef SOFTHAND_HW_H
#define SOFTHAND_HW_H

#include <stdint.h>

/* Timer1 CTC, prescaler 8, OCR1A 259: one PWM tick every 260 * 0.5 us. */
#define PWM_TICK_US 130u
#define PWM_STEPS 256u                          /* ticks per PWM period */
#define PWM_PERIOD_US (PWM_TICK_US * PWM_STEPS) /* 33280 us = 30.05 Hz */

#define N_ADC 9

void hw_init(void);

/* Board clock in microseconds (wraps at 2^32), 0.5 us resolution. */
uint32_t clock_us(void);

/* Set the duty of valve i (0..N-1) from 0.01 % units (0..10000). Returns the
 * duty the pin applies, in 0.01 % units (quantised to 1/256 of a period). */
uint16_t pwm_set(uint8_t i, uint16_t duty);
/* All valves off at once, right now (pins driven low in this call). */
void pwm_vent_all(void);

/* Latest ADC counts, index 0..8 = A0..A8. */
void adc_snapshot(uint16_t out[N_ADC]);

#endif
