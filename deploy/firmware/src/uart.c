#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "uart.h"

/* Always U2X (8 samples per bit): UBRR = F_CPU / (8 * BAUD) - 1, rounded.
 * 1,000,000 baud at 16 MHz -> UBRR 1, exact. 115200 -> UBRR 16, +2.1 %
 * (what the Arduino core uses too). */
#define UBRR_VALUE_2X (((F_CPU) + 4UL * (BAUD)) / (8UL * (BAUD)) - 1UL)
#define BAUD_REAL ((F_CPU) / (8UL * (UBRR_VALUE_2X + 1UL)))
#define BAUD_ERR_PERMILLE                                                                  \
    ((BAUD_REAL > (BAUD) ? BAUD_REAL - (BAUD) : (BAUD) - BAUD_REAL) * 1000UL / (BAUD))
#if BAUD_ERR_PERMILLE > 25
#error "BAUD is more than 2.5 % off at this F_CPU with U2X"
#endif

static volatile uint8_t rx_buf[256];
static volatile uint8_t rx_head, rx_tail; /* head: ISR writes, tail: main reads */
static volatile uint8_t tx_buf[256];
static volatile uint8_t tx_head, tx_tail; /* head: main writes, tail: ISR reads */
volatile uint16_t uart_rx_overruns;

void uart_init(void) {
    /* U2X before UBRR: simavr 1.6 computes its byte time when UBRR is
     * written and ignores a later U2X (it then runs at half the baud). */
    UCSR0A = _BV(U2X0);
    UBRR0H = (uint8_t)(UBRR_VALUE_2X >> 8);
    UBRR0L = (uint8_t)UBRR_VALUE_2X;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(USART0_RX_vect) {
    uint8_t status = UCSR0A;
    uint8_t c = UDR0;
    if (status & (_BV(FE0) | _BV(DOR0)))
        uart_rx_overruns++; /* byte still passed on: the frame CRC decides */
    uint8_t next = rx_head + 1;
    if (next == rx_tail) {
        uart_rx_overruns++;
        return;
    }
    rx_buf[rx_head] = c;
    rx_head = next;
}

ISR(USART0_UDRE_vect) {
    uint8_t t = tx_tail;
    if (t == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[t];
    tx_tail = t + 1;
}

int16_t uart_getc(void) {
    uint8_t t = rx_tail;
    if (t == rx_head)
        return -1;
    uint8_t c = rx_buf[t];
    rx_tail = t + 1;
    return c;
}

uint8_t uart_write(const uint8_t *data, uint8_t len) {
    uint8_t head = tx_head;
    uint8_t used = head - tx_tail; /* 8-bit wrap arithmetic */
    if ((uint16_t)used + len > 255)
        return 0;
    for (uint8_t i = 0; i < len; i++)
        tx_buf[(uint8_t)(head + i)] = data[i];
    tx_head = head + len;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { UCSR0B |= _BV(UDRIE0); }
    return 1;
}
