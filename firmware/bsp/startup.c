/* Reset and the vector table of the Cortex-M4 (PM0214 §2.3.4): the initial stack pointer, the reset
 * handler and the system exceptions. No peripheral interrupt is enabled (a polled design), so the
 * table ends after SysTick. Every fault parks the core with the bridges' enables left as the BSP set
 * them last; the IWDG then resets the board, which boots disarmed. */
#include <stdint.h>

#include "stm32f407.h"

extern uint32_t _estack, _sidata, _sdata, _edata, _sbss, _ebss;
int main(void);

void Reset_Handler(void);
void Fault_Handler(void);

void Fault_Handler(void)
{
    for (;;) {
    }
}

void Reset_Handler(void)
{
    const uint32_t *from = &_sidata;
    for (uint32_t *to = &_sdata; to < &_edata;)
        *to++ = *from++;
    for (uint32_t *to = &_sbss; to < &_ebss;)
        *to++ = 0;
    SCB_CPACR |= 0xFu << 20;   /* CP10, CP11: full access to the FPU */
    __asm volatile("dsb\n\tisb");
    main();
    for (;;) {
    }
}

/* memcpy and memset, which GCC may emit for structure copies even in freestanding code */
void *memcpy(void *restrict to, const void *restrict from, unsigned int n);
void *memset(void *to, int value, unsigned int n);
void *memcpy(void *restrict to, const void *restrict from, unsigned int n)
{
    uint8_t *t = to;
    const uint8_t *f = from;
    while (n--)
        *t++ = *f++;
    return to;
}
void *memset(void *to, int value, unsigned int n)
{
    uint8_t *t = to;
    while (n--)
        *t++ = (uint8_t)value;
    return to;
}

__attribute__((section(".isr_vector"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))&_estack, Reset_Handler,
    Fault_Handler,   /* NMI */
    Fault_Handler,   /* HardFault */
    Fault_Handler,   /* MemManage */
    Fault_Handler,   /* BusFault */
    Fault_Handler,   /* UsageFault */
    0, 0, 0, 0,
    Fault_Handler,   /* SVCall */
    Fault_Handler,   /* DebugMonitor */
    0,
    Fault_Handler,   /* PendSV */
    Fault_Handler,   /* SysTick */
};
