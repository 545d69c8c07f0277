/* Cortex-M4 startup for the STM32F411: vector table, .data/.bss initialisation, main(). */
#include <stdint.h>

extern uint32_t _estack, _sidata, _sdata, _edata, _sbss, _ebss;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void SysTick_Handler(void);
void USART1_IRQHandler(void);

void Default_Handler(void)
{
    for (;;) {
    }
}

void Reset_Handler(void)
{
    uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    /* enable the FPU before any float code, including in main's callees */
    *(volatile uint32_t *)0xE000ED88u |= (0xFu << 20);
    (void)main();
    for (;;) {
    }
}

typedef void (*vector_t)(void);

/* 16 core exceptions + 86 STM32F411 interrupts; USART1 is IRQ 37. */
__attribute__((section(".isr_vector"), used)) static const vector_t VECTORS[16 + 86] = {
    [0] = (vector_t)(uintptr_t)&_estack,
    [1] = Reset_Handler,
    [2] = Default_Handler,  /* NMI */
    [3] = Default_Handler,  /* HardFault */
    [4] = Default_Handler,  /* MemManage */
    [5] = Default_Handler,  /* BusFault */
    [6] = Default_Handler,  /* UsageFault */
    [11] = Default_Handler, /* SVCall */
    [14] = Default_Handler, /* PendSV */
    [15] = SysTick_Handler,
    [16 + 37] = USART1_IRQHandler,
};
