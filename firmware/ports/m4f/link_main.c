/* Cortex-M4F port of the CAN link (QEMU mps2-an386): the runtime and its codec on CMSDK APB UART0
 * (0x40004000) in python-can's `serial` framing, the byte stream of ports/host/nc_fc_link_main.c:
 *
 *   0xAA, timestamp u32 LE (ms since boot), DLC u8, arbitration id u32 LE, DLC data bytes, 0xBB
 *
 * Same control loop as the host process: a complete state steps the runtime at once and FC_COMMAND, FC_STATUS
 * go out; without a state for 1.5 control periods it steps on its own timer (SysTick, polled as a free-running
 * 24-bit down-counter at the processor clock), then every period; a state within half a period of the last
 * step is taken as input without a step of its own. Polled, no interrupts: the UART's one-byte receive buffer
 * is read whenever it is full (QEMU holds the rest of the stream back until it is read: no overrun), and the
 * transmit side is fed from a ring buffer one byte whenever the UART can take one.
 *
 * Run (UART0 as a TCP server the ground station connects to with socket://127.0.0.1:PORT):
 *   qemu-system-arm -M mps2-an386 -cpu cortex-m4 -display none -monitor none \
 *     -semihosting-config enable=on,target=native -serial tcp:127.0.0.1:PORT,server=on,wait=off,nodelay=on \
 *     -kernel nc_fc_link.elf
 * nodelay=on matters: QEMU writes the UART's bytes to the socket one at a time, and with Nagle's algorithm
 * each reply would wait for the ground's delayed acknowledgement (~40 ms measured).
 * Without -icount QEMU's SysTick runs on the host's clock, which is what a real-time link needs. The boot
 * self-test result is printed through semihosting. A UART has no connections: the counters resynchronise by the
 * rule of core/nc_can.h, and the arm token changes only at boot and on requests.
 */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "nc_can.h"
#include "nc_fc.h"
#include "nc_link.h"
#include "netcatch_can.h"
#include "netcatch_params.h"

extern void initialise_monitor_handles(void);

/* mps2-an386: 25 MHz system clock (SysTick's processor clock and the UART's PCLK). */
#define NC_M4F_CLOCK_HZ 25000000u
#define NC_TICKS_PER_PERIOD ((uint64_t)(NC_FIRMWARE_CONTROL_PERIOD_S * NC_M4F_CLOCK_HZ + 0.5))

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

#define UART0_DATA (*(volatile uint32_t *)0x40004000u)
#define UART0_STATE (*(volatile uint32_t *)0x40004004u)
#define UART0_CTRL (*(volatile uint32_t *)0x40004008u)
#define UART0_BAUDDIV (*(volatile uint32_t *)0x40004010u)
#define UART_STATE_TXFULL 0x1u
#define UART_STATE_RXFULL 0x2u
#define UART_CTRL_TX_EN 0x1u
#define UART_CTRL_RX_EN 0x2u
/* 25 MHz / 27 = 926 kbaud: the link needs ~10 kB/s from the ground (five state frames per period). */
#define UART_BAUDDIV 27u

#define NC_TX_SIZE 512u /* a power of two */
#ifndef NC_IDLE_LOOPS
#define NC_IDLE_LOOPS "200"
#endif

static nc_fc nc_the_fc;
static nc_can_rx nc_the_rx;

/* A 64-bit tick clock from the 24-bit SysTick counter, polled far more often than its 0.67 s wrap. */
static uint64_t nc_ticks;
static uint32_t nc_last_cvr;

static uint64_t nc_now(void)
{
    uint32_t cvr = SYST_CVR;
    nc_ticks += (nc_last_cvr - cvr) & 0x00FFFFFFu; /* counts down */
    nc_last_cvr = cvr;
    return nc_ticks;
}

/* Transmit ring: whole frames in, one byte out whenever the UART's buffer is free. */
static uint8_t nc_tx[NC_TX_SIZE];
static uint32_t nc_tx_head, nc_tx_tail, nc_tx_dropped;

static void nc_tx_pump(void)
{
    while (nc_tx_tail != nc_tx_head && !(UART0_STATE & UART_STATE_TXFULL)) {
        UART0_DATA = nc_tx[nc_tx_tail % NC_TX_SIZE];
        nc_tx_tail++;
    }
}

static void nc_queue(const nc_can_frame *f, uint64_t now)
{
    uint8_t b[NC_LINK_MAX_FRAME];
    uint32_t size = nc_link_encode(f, (uint32_t)(now / (NC_M4F_CLOCK_HZ / 1000u)), b);
    if (NC_TX_SIZE - (nc_tx_head - nc_tx_tail) < size) {
        nc_tx_dropped++;
        return;
    }
    for (uint32_t i = 0; i < size; i++) nc_tx[(nc_tx_head + i) % NC_TX_SIZE] = b[i];
    nc_tx_head += size;
}

static nc_link_parser nc_parser;

static uint64_t nc_last_step, nc_deadline;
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

/* Every byte the UART holds, each frame acted on in stream order. */
static void nc_receive(void)
{
    while (UART0_STATE & UART_STATE_RXFULL) {
        uint8_t byte = (uint8_t)UART0_DATA;
        nc_can_frame f;
        if (!nc_link_parser_push(&nc_parser, byte, &f)) continue;
        /* No RNG on this board: arrival times in 40 ns ticks are what make the arm token new. The clock is a
         * device read (costly under QEMU), so it is read where a token may be drawn next (the link's first
         * valid frame, a request) and, below, at every complete state. */
        if (nc_the_rx.arm_token == 0 || f.id == NC_CAN_GS_CONTROL_ID) nc_can_rx_stir(&nc_the_rx, (uint32_t)nc_now());
        uint32_t before = nc_the_rx.states_completed;
        nc_can_receive(&nc_the_rx, &nc_the_fc, &f);
        if (nc_the_rx.states_completed == before) continue;
        uint64_t now = nc_now();
        nc_can_rx_stir(&nc_the_rx, (uint32_t)now);
        if (now - nc_last_step >= NC_TICKS_PER_PERIOD / 2) nc_step(now); /* else: input without a step */
        nc_deadline = now + NC_TICKS_PER_PERIOD + NC_TICKS_PER_PERIOD / 2;
    }
}

/* A pause between polls with no device access: every UART or SysTick register read is an emulated device
 * access under QEMU's global lock, which the thread that moves the TCP stream into the UART needs too
 * (measured: state -> command ~2 ms with the pause, ~4 ms without). */
static void nc_idle(void)
{
    __asm__ volatile("mov r0, #" NC_IDLE_LOOPS "\n1:\n\tsubs r0, r0, #1\n\tbne 1b" ::: "r0", "cc");
}

int main(void)
{
    initialise_monitor_handles();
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
    nc_last_cvr = SYST_CVR;
    UART0_BAUDDIV = UART_BAUDDIV;
    UART0_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN;

    uint64_t now = nc_now();
    nc_last_step = now - NC_TICKS_PER_PERIOD;
    nc_deadline = now + NC_TICKS_PER_PERIOD;
    for (;;) {
        nc_receive();
        nc_tx_pump();
        nc_idle();
        if (nc_now() >= nc_deadline) {
            nc_receive(); /* a state already there is never overtaken by a timer step */
            now = nc_now();
            if (now >= nc_deadline) {
                nc_step(now);
                nc_deadline += NC_TICKS_PER_PERIOD;
                if (nc_deadline <= now) nc_deadline = now + NC_TICKS_PER_PERIOD;
            }
        }
    }
}
