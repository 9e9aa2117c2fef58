/* Cortex-M4F start-up (every board of ports/m4f; also the FPU-free Cortex-M3 image): vector table, .data/.bss
 * set-up, FPU enable where there is one, main. */
#include <stdint.h>
#include <stdlib.h>

extern uint32_t _stack_top, _data_load, _data_start, _data_end, _bss_start, _bss_end;
int main(void);
void nc_reset_handler(void);
void nc_fault_handler(void);
/* A port that enables interrupts defines these (link_main.c: the 1 kHz SysTick, the UART's receive interrupt,
 * the only external interrupt it enables); without them they are faults. */
void nc_systick_handler(void) __attribute__((weak, alias("nc_fault_handler")));
void nc_irq_handler(void) __attribute__((weak, alias("nc_fault_handler")));

/* 32 external interrupts, all to nc_irq_handler (ast1030's UART5 is IRQ 8). */
#define NC_EXTERNAL_IRQS 32
#define NC_IRQ_4 (uintptr_t)nc_irq_handler, (uintptr_t)nc_irq_handler, (uintptr_t)nc_irq_handler, \
    (uintptr_t)nc_irq_handler
#define NC_IRQ_32 NC_IRQ_4, NC_IRQ_4, NC_IRQ_4, NC_IRQ_4, NC_IRQ_4, NC_IRQ_4, NC_IRQ_4, NC_IRQ_4

/* Initial stack pointer, reset, NMI, HardFault, MemManage, BusFault, UsageFault, reserved, SVCall, debug monitor,
 * reserved, PendSV, SysTick, then the external interrupts. */
__attribute__((section(".vectors"), used)) static const uintptr_t nc_vectors[16 + NC_EXTERNAL_IRQS] = {
    (uintptr_t)&_stack_top, (uintptr_t)nc_reset_handler, (uintptr_t)nc_fault_handler, (uintptr_t)nc_fault_handler,
    (uintptr_t)nc_fault_handler, (uintptr_t)nc_fault_handler, (uintptr_t)nc_fault_handler,
    [15] = (uintptr_t)nc_systick_handler, NC_IRQ_32,
};

void nc_fault_handler(void)
{
    exit(3); /* semihosting exit: QEMU ends with a failure status instead of hanging */
}

void nc_reset_handler(void)
{
#ifdef __ARM_FP /* not on a soft-float build: a Cortex-M3 has no CPACR */
    volatile uint32_t *cpacr = (volatile uint32_t *)0xE000ED88u;
    *cpacr |= 0xFu << 20; /* CP10 and CP11 full access: the FPU, before any float instruction */
    __asm__ volatile("dsb\n\tisb");
#endif
    const uint32_t *src = &_data_load;
    for (uint32_t *dst = &_data_start; dst < &_data_end;) *dst++ = *src++;
    for (uint32_t *dst = &_bss_start; dst < &_bss_end;) *dst++ = 0;
    exit(main());
}

/* newlib's exit calls these; linked with -nostartfiles there is no crti/crtn to provide them. */
void _init(void) {}
void _fini(void) {}
