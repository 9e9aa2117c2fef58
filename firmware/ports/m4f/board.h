/* What the M4F link (link_main.c) needs of its board: the processor clock (SysTick's source) and a byte UART
 * with a receive interrupt. board_ast1030.c is QEMU's ast1030-evb; a flight computer's board goes beside it. */
#ifndef NC_BOARD_H
#define NC_BOARD_H

#include <stdint.h>

extern const uint32_t nc_board_clock_hz;
extern const uint32_t nc_board_uart_irq; /* its external interrupt number */

void nc_board_uart_init(void); /* 8N1, receive interrupt on (the NVIC is the caller's) */
void nc_board_uart_irq_acknowledge(void); /* before the handler reads the bytes: one arriving after re-raises */
int nc_board_uart_readable(void); /* a received byte is waiting */
uint8_t nc_board_uart_read(void);
int nc_board_uart_writable(void); /* the transmitter takes one more byte */
void nc_board_uart_write(uint8_t byte);

#endif
