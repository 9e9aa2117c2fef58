/* Cortex-M4F port of the CAN link: the runtime and its codec on the board's UART (board.h; QEMU's ast1030-evb)
 * in python-can's `serial` framing, the byte stream of ports/host/nc_fc_link_main.c:
 *
 *   0xAA, timestamp u32 LE (ms since boot), DLC u8, arbitration id u32 LE, DLC data bytes, 0xBB
 *
 * Same control loop as the host process: a complete state steps the runtime at once and FC_COMMAND, FC_STATUS
 * go out; without a state for 1.5 control periods it steps on its own timer, then every period; a state within
 * half a period of the last step is taken as input without a step of its own.
 * Interrupt driven, sleeping in WFI between interrupts (a polling loop kept both of QEMU's threads at ~85 % of a
 * core each and starved the ground station's processes on a 2-core host): the UART's receive interrupt moves
 * its bytes into a ring the main loop parses; SysTick interrupts at 1 kHz, counting milliseconds (the clock is
 * that count plus the counter's value) and waking the loop for the timer steps and the transmit ring, which
 * is fed to the UART whenever it can take a byte.
 *
 * Run (the UART as a TCP server the ground station connects to with socket://127.0.0.1:PORT; the command is
 * groundstation/session.py qemu_link_command):
 *   qemu-system-arm -M ast1030-evb -display none -monitor none -semihosting-config enable=on,target=native \
 *     -serial tcp:127.0.0.1:PORT,server=on,wait=off,nodelay=on -kernel nc_fc_link.elf
 * nodelay=on matters: QEMU writes the UART's bytes to the socket one at a time, and with Nagle's algorithm
 * each reply would wait for the ground's delayed acknowledgement (~40 ms measured).
 * Without -icount QEMU's SysTick runs on the host's clock, which is what a real-time link needs. The boot
 * self-test result is printed through semihosting. A UART has no connections: the counters resynchronise by the
 * rule of core/nc_can.h, and the arm token changes only at boot and on requests.
 */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "board.h"
#include "nc_can.h"
#include "nc_fc.h"
#include "nc_link.h"
#include "netcatch_can.h"
#include "netcatch_params.h"

extern void initialise_monitor_handles(void);

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

#define NC_TX_SIZE 512u /* powers of two */
#define NC_RX_SIZE 512u
#define NVIC_ISER0 (*(volatile uint32_t *)0xE000E100u)

static nc_fc nc_the_fc;
static nc_can_rx nc_the_rx;

/* The clock in processor ticks: SysTick counts down from nc_ticks_per_ms - 1 and interrupts at every reload.
 * A reload whose interrupt has not been taken yet (QEMU raises it from its I/O thread, a little after the
 * counter has wrapped) reads as time going back; it is counted as the millisecond it is. */
static volatile uint32_t nc_ms;
static uint32_t nc_ticks_per_ms;
static uint64_t nc_last_now;

void nc_systick_handler(void)
{
    nc_ms++;
}

static uint64_t nc_now(void)
{
    uint32_t ms, cvr;
    do {
        ms = nc_ms;
        cvr = SYST_CVR;
    } while (ms != nc_ms);
    uint64_t now = (uint64_t)ms * nc_ticks_per_ms + (nc_ticks_per_ms - 1u - cvr);
    if (now < nc_last_now) now += nc_ticks_per_ms;
    nc_last_now = now;
    return now;
}

/* Receive ring, filled by the UART's interrupt, emptied by the main loop. Bytes that find it full are counted
 * (the parser then drops the broken frame, counted by the link). */
static uint8_t nc_rx[NC_RX_SIZE];
static volatile uint32_t nc_rx_head, nc_rx_tail, nc_rx_overflows;

static void nc_rx_drain(void)
{
    while (nc_board_uart_readable()) {
        uint8_t byte = nc_board_uart_read();
        if (nc_rx_head - nc_rx_tail == NC_RX_SIZE) {
            nc_rx_overflows++;
            continue;
        }
        nc_rx[nc_rx_head % NC_RX_SIZE] = byte;
        nc_rx_head++;
    }
}

void nc_irq_handler(void)
{
    nc_board_uart_irq_acknowledge();
    nc_rx_drain();
}

/* Transmit ring: whole frames in, one byte out whenever the UART's buffer is free. */
static uint8_t nc_tx[NC_TX_SIZE];
static uint32_t nc_tx_head, nc_tx_tail, nc_tx_dropped;

static void nc_tx_pump(void)
{
    while (nc_tx_tail != nc_tx_head && nc_board_uart_writable()) {
        nc_board_uart_write(nc_tx[nc_tx_tail % NC_TX_SIZE]);
        nc_tx_tail++;
    }
}

static void nc_queue(const nc_can_frame *f, uint64_t now)
{
    uint8_t b[NC_LINK_MAX_FRAME];
    uint32_t size = nc_link_encode(f, (uint32_t)(now / (nc_board_clock_hz / 1000u)), b);
    if (NC_TX_SIZE - (nc_tx_head - nc_tx_tail) < size) {
        nc_tx_dropped++;
        return;
    }
    for (uint32_t i = 0; i < size; i++) nc_tx[(nc_tx_head + i) % NC_TX_SIZE] = b[i];
    nc_tx_head += size;
}

static nc_link_parser nc_parser;

static uint64_t nc_ticks_per_period, nc_last_step, nc_deadline;
static uint8_t nc_command_counter, nc_status_counter;

static void nc_step(uint64_t now)
{
    nc_fc_output out = nc_fc_step(&nc_the_fc);
    nc_can_frame f;
    nc_can_command_frame(&out, nc_command_counter++, &f);
    nc_queue(&f, now);
    nc_can_status_frame(&nc_the_fc, &nc_the_rx, (uint16_t)(nc_the_fc.period & 0xFFFFu), nc_status_counter++, &f);
    nc_queue(&f, now);
    nc_tx_pump();
    nc_last_step = now;
}

/* Every byte received so far, each frame acted on in stream order. */
static void nc_receive(void)
{
    while (nc_rx_tail != nc_rx_head) {
        uint8_t byte = nc_rx[nc_rx_tail % NC_RX_SIZE];
        nc_rx_tail++;
        nc_can_frame f;
        if (!nc_link_parser_push(&nc_parser, byte, &f)) continue;
        /* No RNG on these boards: arrival times in processor clock ticks are what make the arm token new. The
         * clock is a device read (costly under QEMU), so it is read where a token may be drawn next (the link's
         * first valid frame, a request) and, below, at every complete state. */
        if (nc_the_rx.arm_token == 0 || f.id == NC_CAN_GS_CONTROL_ID) nc_can_rx_stir(&nc_the_rx, (uint32_t)nc_now());
        uint32_t before = nc_the_rx.states_completed;
        nc_can_receive(&nc_the_rx, &nc_the_fc, &f);
        if (nc_the_rx.states_completed == before) continue;
        uint64_t now = nc_now();
        nc_can_rx_stir(&nc_the_rx, (uint32_t)now);
        if (now - nc_last_step >= nc_ticks_per_period / 2) nc_step(now); /* else: input without a step */
        nc_deadline = now + nc_ticks_per_period + nc_ticks_per_period / 2;
    }
}

/* Sleeps until the next interrupt unless one has already brought bytes: with interrupts masked, a receive
 * interrupt that came after the ring was last emptied still wakes WFI, and is taken after it. */
static void nc_sleep(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    nc_rx_drain(); /* bytes below the FIFO's trigger level raise no interrupt until its timeout */
    if (nc_rx_tail == nc_rx_head) __asm__ volatile("dsb\n\twfi" ::: "memory");
    __asm__ volatile("cpsie i\n\tisb" ::: "memory");
}

int main(void)
{
    initialise_monitor_handles();
    /* The UART first: the ground may write as soon as the boot line is out, and switching a 16550's FIFO on
     * empties it (bytes received before would be lost). Its interrupt waits for the NVIC, below. */
    nc_board_uart_init();
    SYST_RVR = 0x00FFFFFFu;
    SYST_CVR = 0;
    SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
    nc_fc_init(&nc_the_fc);
    printf("nc_fc_link m4f: selftest %s worst %lu variant %s fingerprint %s%s\n",
           nc_the_fc.selftest_ok ? "ok" : "FAILED", (unsigned long)nc_the_fc.selftest_worst, nc_policy_variant(),
           nc_policy_fingerprint(), nc_the_fc.selftest_ok ? "" : " (the runtime refuses to arm)");
    fflush(stdout);
    /* The token's seed: SysTick after the self-test and the semihosting print (it varies under QEMU, hardly on a
     * board); the first token is drawn only at the ground's first valid frame, its arrival time stirred in. */
    nc_can_rx_init(&nc_the_rx, SYST_CVR);
    nc_ticks_per_ms = nc_board_clock_hz / 1000u;
    nc_ticks_per_period = (uint64_t)(NC_FIRMWARE_CONTROL_PERIOD_S * nc_board_clock_hz + 0.5);
    SYST_CSR = 0;
    SYST_RVR = nc_ticks_per_ms - 1u;
    SYST_CVR = 0;
    SYST_CSR = 7u; /* enabled, interrupt, processor clock */
    NVIC_ISER0 = 1u << nc_board_uart_irq;

    uint64_t now = nc_now();
    nc_last_step = now - nc_ticks_per_period;
    nc_deadline = now + nc_ticks_per_period;
    for (;;) {
        nc_receive(); /* a state already there is never overtaken by a timer step */
        now = nc_now();
        if (now >= nc_deadline) {
            nc_step(now);
            nc_deadline += nc_ticks_per_period;
            if (nc_deadline <= now) nc_deadline = now + nc_ticks_per_period;
        }
        nc_tx_pump();
        nc_sleep();
    }
}
