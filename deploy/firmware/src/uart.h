/* UART0, interrupt driven: RX and TX ring buffers of 256 bytes each. */
#ifndef SOFTHAND_UART_H
#define SOFTHAND_UART_H

#include <stdint.h>

#ifndef BAUD
#define BAUD 1000000UL
#endif

void uart_init(void);
/* Next received byte, or -1 when the RX ring is empty. */
int16_t uart_getc(void);
/* Queue len bytes as a unit; returns 0 (and queues nothing) when the TX ring
 * has not room for all of them. */
uint8_t uart_write(const uint8_t *data, uint8_t len);
/* Bytes lost because the RX ring was full (wraps). */
extern volatile uint16_t uart_rx_overruns;

#endif
