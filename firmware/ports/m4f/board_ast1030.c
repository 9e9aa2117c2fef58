/* QEMU ast1030-evb (ASPEED AST1030, a Cortex-M4F): UART5, QEMU's first serial port, a 16550 at 0x7E784000 with
 * registers 4 bytes apart; 200 MHz system clock. Its 16-byte receive FIFO, triggered at 14, lets QEMU hand
 * the TCP stream over up to 14 bytes at a time where mps2-an386's CMSDK UART takes one, too slow for the 100 Hz
 * link under QEMU (docs/reliability.md). */
#include "board.h"

#define UART5_REG(offset) (*(volatile uint32_t *)(0x7E784000u + (offset)))
#define UART_RBR_THR UART5_REG(0x00u)
#define UART_DLL UART5_REG(0x00u) /* with LCR.DLAB */
#define UART_DLM UART5_REG(0x04u) /* with LCR.DLAB */
#define UART_IER UART5_REG(0x04u)
#define UART_FCR UART5_REG(0x08u)
#define UART_LCR UART5_REG(0x0Cu)
#define UART_LSR UART5_REG(0x14u)
#define UART_LCR_8N1 0x03u
#define UART_LCR_DLAB 0x80u
#define UART_FCR_ENABLE_CLEAR_TRIGGER_14 0xC7u /* FIFOs on, both cleared, receive trigger at 14 bytes */
#define UART_IER_RECEIVED 0x01u
#define UART_LSR_DATA_READY 0x01u
#define UART_LSR_THR_EMPTY 0x20u

const uint32_t nc_board_clock_hz = 200000000u;
const uint32_t nc_board_uart_irq = 8u;

void nc_board_uart_init(void)
{
    UART_LCR = UART_LCR_DLAB;
    UART_DLL = 1u; /* the fastest divisor; QEMU does not pace the bytes by it */
    UART_DLM = 0u;
    UART_LCR = UART_LCR_8N1;
    UART_FCR = UART_FCR_ENABLE_CLEAR_TRIGGER_14;
    UART_IER = UART_IER_RECEIVED; /* at the trigger level, or 4 character times after the last byte */
}

/* Reading the FIFO below its trigger level clears the 16550's receive interrupt. */
void nc_board_uart_irq_acknowledge(void) {}

int nc_board_uart_readable(void) { return (UART_LSR & UART_LSR_DATA_READY) != 0; }
uint8_t nc_board_uart_read(void) { return (uint8_t)UART_RBR_THR; }
/* THRE means the whole transmit FIFO is empty: one byte at a time keeps the check to one register. */
int nc_board_uart_writable(void) { return (UART_LSR & UART_LSR_THR_EMPTY) != 0; }
void nc_board_uart_write(uint8_t byte) { UART_RBR_THR = byte; }
