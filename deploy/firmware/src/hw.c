#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "hw.h"
#include "proto.h"

/* ------------------------------------------------------------ valve pins */

#define V1_PORT PORTE
#define V1_DDR DDRE
#define V1_BIT PE4 /* D2 */
#define V2_PORT PORTE
#define V2_DDR DDRE
#define V2_BIT PE5 /* D3 */
#define V3_PORT PORTG
#define V3_DDR DDRG
#define V3_BIT PG5 /* D4 */

static inline void valves_all_off(void) {
    V1_PORT &= (uint8_t)~_BV(V1_BIT);
    V2_PORT &= (uint8_t)~_BV(V2_BIT);
    V3_PORT &= (uint8_t)~_BV(V3_BIT);
}

/*
 * Runs before main() and before .data/.bss are set up: valves driven low at
 * once, and the watchdog disarmed (after a watchdog reset it stays enabled
 * with the shortest timeout, which would reset us again during start-up).
 */
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void) {
    /* D2/D3 (PE4/PE5) double as INT4/INT5. Their interrupts stay masked
     * (EIMSK = 0), but set them to "any edge" rather than the reset default
     * "low level" before the pins are touched: simavr 1.6 polls a pin in
     * low-level mode every cycle while it is low, masked or not, which made
     * the simulation ~20x slower. No effect on the real board. */
    EIMSK = 0;
    EICRB = _BV(ISC40) | _BV(ISC50);
    valves_all_off();
    V1_DDR |= _BV(V1_BIT);
    V2_DDR |= _BV(V2_BIT);
    V3_DDR |= _BV(V3_BIT);
    MCUSR = 0;
    wdt_disable();
}

/* -------------------------------------------------------- clock and PWM */

static volatile uint32_t tick_us; /* advanced by PWM_TICK_US per tick */
static volatile uint8_t pwm_phase;
static volatile uint16_t pwm_steps[N_FINGERS]; /* 0..256 ticks on per period */

/*
 * One tick: a valve is switched on at phase 0 when its steps > 0, and off as
 * soon as phase >= steps. A lower duty takes effect within one tick; a higher
 * one extends the current pulse or waits for the next period start, so no
 * period carries two pulses.
 */
ISR(TIMER1_COMPA_vect) {
    tick_us += PWM_TICK_US;
    uint8_t ph = pwm_phase + 1;
    pwm_phase = ph;
    uint16_t s;
    s = pwm_steps[0];
    if (ph >= s) V1_PORT &= (uint8_t)~_BV(V1_BIT);
    else if (ph == 0) V1_PORT |= _BV(V1_BIT);
    s = pwm_steps[1];
    if (ph >= s) V2_PORT &= (uint8_t)~_BV(V2_BIT);
    else if (ph == 0) V2_PORT |= _BV(V2_BIT);
    s = pwm_steps[2];
    if (ph >= s) V3_PORT &= (uint8_t)~_BV(V3_BIT);
    else if (ph == 0) V3_PORT |= _BV(V3_BIT);
}

uint32_t clock_us(void) {
    uint32_t base;
    uint16_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        base = tick_us;
        t = TCNT1;
        /* compare match happened but its ISR has not run yet */
        if ((TIFR1 & _BV(OCF1A)) && t < 200)
            base += PWM_TICK_US;
    }
    return base + (t >> 1);
}

uint16_t pwm_set(uint8_t i, uint16_t duty) {
    if (duty > DUTY_FULL)
        duty = DUTY_FULL;
    uint16_t steps = (uint16_t)(((uint32_t)duty * PWM_STEPS + DUTY_FULL / 2) / DUTY_FULL);
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { pwm_steps[i] = steps; }
    return (uint16_t)(((uint32_t)steps * DUTY_FULL + PWM_STEPS / 2) / PWM_STEPS);
}

void pwm_vent_all(void) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        for (uint8_t i = 0; i < N_FINGERS; i++)
            pwm_steps[i] = 0;
        valves_all_off();
    }
}

/* ------------------------------------------------------------------ ADC */

static volatile uint16_t adc_val[N_ADC];
static volatile uint8_t adc_idx;

static inline void adc_select(uint8_t ch) {
    /* AVcc reference (REFS0), right adjusted; ch 8..15 need MUX5 */
    if (ch & 8)
        ADCSRB |= _BV(MUX5);
    else
        ADCSRB &= (uint8_t)~_BV(MUX5);
    ADMUX = _BV(REFS0) | (ch & 7);
}

/* Round robin A0..A8; each conversion is started from the previous one's
 * interrupt. ADC clock 16 MHz / 64 = 250 kHz: 52 us per conversion, every
 * channel refreshed every ~470 us (~2.1 kHz), above the highest sensor rate. */
ISR(ADC_vect) {
    uint16_t v = ADC; /* ADCL then ADCH, before the mux changes */
    uint8_t i = adc_idx;
    adc_val[i] = v;
    if (++i >= N_ADC)
        i = 0;
    adc_idx = i;
    adc_select(i);
    ADCSRA |= _BV(ADSC);
}

void adc_snapshot(uint16_t out[N_ADC]) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        for (uint8_t i = 0; i < N_ADC; i++)
            out[i] = adc_val[i];
    }
}

/* ----------------------------------------------------------------- init */

void hw_init(void) {
    /* Timer1: CTC (WGM12), TOP = OCR1A = 259, clk/8 -> 130 us per tick */
    TCCR1A = 0;
    TCCR1B = 0;
    TCNT1 = 0;
    TCCR1B = _BV(WGM12); /* CTC first, then TOP, then start the clock */
    OCR1A = 259;
    TIMSK1 = _BV(OCIE1A);
    TCCR1B = _BV(WGM12) | _BV(CS11);

    /* ADC: digital input buffers off on A0..A8, prescaler 64, interrupt */
    DIDR0 = 0xFF;
    DIDR2 = 0x01;
    adc_idx = 0;
    adc_select(0);
    ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1);
    ADCSRA |= _BV(ADSC);
}
