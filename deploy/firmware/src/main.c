/*
 * softhand Fluidic Control Board firmware (ATmega2560, Arduino Mega 2560).
 *
 * Speaks serial protocol v1 (docs/serial-protocol.md) on UART0: sends HELLO,
 * SENSORS at the configured rate and STATUS at 1 Hz / on flag change;
 * receives DUTY, CONFIG and HELLO_REQ. Vents every valve when no valid DUTY
 * frame came for 200 ms. The AVR hardware watchdog (120 ms) resets a hung
 * main loop; the valves are off from reset until a DUTY frame arrives.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <string.h>

#include "hw.h"
#include "proto.h"
#include "uart.h"

#ifndef FIRMWARE_VERSION
#define FIRMWARE_VERSION "fcb-1.0"
#endif
#ifdef SIMAVR
#define BOARD_KIND BOARD_FCB_SIMAVR
#else
#define BOARD_KIND BOARD_FCB
#endif

#define DEFAULT_RATE_HZ 60u
#define DUTY_TIMEOUT_US 200000UL
#define STATUS_PERIOD_US 1000000UL

static uint16_t tx_seq;
static uint16_t sensor_rate = DEFAULT_RATE_HZ;
static uint32_t sensor_period_us, sensor_period_rem, sensor_rem_acc;
static uint32_t next_sensor_us;
static uint32_t last_status_us;
static uint32_t last_duty_us;

/* Boot state: valves vented and bit 0 set (no host has driven them yet);
 * watchdog_trips counts only vents of valves a host was driving. */
static uint8_t flags = FLAG_WATCHDOG_VENTED;
static uint8_t flags_sent = 0xFF; /* forces a STATUS after boot */
static uint16_t watchdog_trips;
static uint16_t rx_good, rx_bad;
static uint16_t applied_duty[N_FINGERS];

static uint8_t rx_frame[MAX_ENCODED_LEN];
static uint8_t rx_len;
static uint8_t rx_overlong;

static void send(uint8_t type, const uint8_t *payload, uint8_t len) {
    uint8_t out[48];
    uint8_t n = proto_build_frame(type, tx_seq, payload, len, out);
    tx_seq++; /* counted even when dropped: the host sees the gap */
    uart_write(out, n);
}

static void send_hello(void) {
    uint8_t p[LEN_HELLO];
    memset(p, 0, sizeof p);
    p[0] = PROTOCOL_VERSION;
    p[1] = N_FINGERS;
    put_u16(p + 2, sensor_rate);
    p[4] = BOARD_KIND;
    const char *fw = FIRMWARE_VERSION;
    for (uint8_t i = 0; i < 8 && fw[i]; i++)
        p[5 + i] = (uint8_t)fw[i];
    send(T_HELLO, p, sizeof p);
}

static void send_status(uint32_t now) {
    uint8_t p[LEN_STATUS];
    put_u32(p, now);
    p[4] = flags;
    put_u16(p + 5, watchdog_trips);
    put_u16(p + 7, rx_good);
    put_u16(p + 9, rx_bad);
    for (uint8_t i = 0; i < N_FINGERS; i++)
        put_u16(p + 11 + 2 * i, applied_duty[i]);
    send(T_STATUS, p, sizeof p);
    flags_sent = flags;
    last_status_us = now;
}

static void send_sensors(uint32_t now) {
    uint16_t a[N_ADC];
    uint8_t p[LEN_SENSORS];
    adc_snapshot(a);
    put_u32(p, now);
    for (uint8_t f = 0; f < N_FINGERS; f++) {
        put_u16(p + 4 + 6 * f, a[f]);     /* flex:     A0, A1, A2 */
        put_u16(p + 6 + 6 * f, a[3 + f]); /* FSR:      A3, A4, A5 */
        put_u16(p + 8 + 6 * f, a[6 + f]); /* pressure: A6, A7, A8 */
    }
    send(T_SENSORS, p, sizeof p);
}

static void set_rate(uint16_t hz, uint32_t now) {
    sensor_rate = hz;
    sensor_period_us = 1000000UL / hz;
    sensor_period_rem = 1000000UL % hz;
    sensor_rem_acc = 0;
    next_sensor_us = now + sensor_period_us;
}

static void update_active_flag(void) {
    uint8_t any = 0;
    for (uint8_t i = 0; i < N_FINGERS; i++)
        any |= applied_duty[i] != 0;
    if (any)
        flags |= FLAG_ACTIVE;
    else
        flags &= (uint8_t)~FLAG_ACTIVE;
}

static void handle_frame(void) {
    uint8_t raw[MAX_ENCODED_LEN];
    uint8_t type, plen;
    uint16_t seq;
    if (proto_parse(rx_frame, rx_len, raw, &type, &seq, &plen) != RX_OK) {
        rx_bad++;
        return;
    }
    rx_good++;
    const uint8_t *p = raw + 3;
    uint32_t now = clock_us();
    switch (type) {
    case T_DUTY:
        for (uint8_t i = 0; i < N_FINGERS; i++)
            applied_duty[i] = pwm_set(i, get_u16(p + 2 * i));
        last_duty_us = now;
        flags &= (uint8_t)~FLAG_WATCHDOG_VENTED;
        update_active_flag();
        break;
    case T_CONFIG:
        set_rate(get_u16(p), now);
        send_hello();
        break;
    case T_HELLO_REQ:
        send_hello();
        break;
    }
}

/* Byte-level framing: 0x00 ends a frame; more than MAX_ENCODED_LEN bytes
 * without one is one bad frame, and bytes are dropped up to the next 0x00. */
static void rx_byte(uint8_t c) {
    if (c == 0) {
        if (rx_overlong)
            rx_overlong = 0;
        else if (rx_len)
            handle_frame();
        rx_len = 0;
        return;
    }
    if (rx_overlong)
        return;
    if (rx_len >= MAX_ENCODED_LEN) {
        rx_bad++;
        rx_overlong = 1;
        rx_len = 0;
        return;
    }
    rx_frame[rx_len++] = c;
}

int main(void) {
    hw_init();
    uart_init();
    sei();

    uint32_t now = clock_us();
    set_rate(DEFAULT_RATE_HZ, now);
    last_duty_us = now;
    send_hello();
    wdt_enable(WDTO_120MS);

    uint32_t last_wdr_us = now;
    for (;;) {
        int16_t c;
        uint8_t budget = 64; /* bound the time spent on RX per pass */
        while (budget-- && (c = uart_getc()) >= 0)
            rx_byte((uint8_t)c);

        now = clock_us();
        /* feed the hardware watchdog every 10 ms, not every pass: each WDR
         * costs simavr an ioctl walk over all its I/O modules */
        if (now - last_wdr_us >= 10000UL) {
            wdt_reset();
            last_wdr_us = now;
        }

        if (!(flags & FLAG_WATCHDOG_VENTED) && (now - last_duty_us) >= DUTY_TIMEOUT_US) {
            pwm_vent_all();
            for (uint8_t i = 0; i < N_FINGERS; i++)
                applied_duty[i] = 0;
            flags |= FLAG_WATCHDOG_VENTED;
            update_active_flag();
            watchdog_trips++;
        }

        if ((int32_t)(now - next_sensor_us) >= 0) {
            send_sensors(now);
            next_sensor_us += sensor_period_us;
            sensor_rem_acc += sensor_period_rem;
            if (sensor_rem_acc >= sensor_rate) {
                sensor_rem_acc -= sensor_rate;
                next_sensor_us++;
            }
            if ((int32_t)(now - next_sensor_us) > (int32_t)sensor_period_us)
                next_sensor_us = now + sensor_period_us; /* fell behind: skip */
        }

        if (flags != flags_sent || (now - last_status_us) >= STATUS_PERIOD_US)
            send_status(now);
    }
}
