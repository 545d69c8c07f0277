/*
 * Board HAL for an STM32F411 ("Black Pill", Cortex-M4F) running from its 16 MHz HSI clock.
 * Bare-metal register access (RM0383); no vendor library needed.
 *
 *   telemetry UART  USART1  PA9 TX, PA10 RX (AF7), 115200 8N1, interrupt-driven ring buffers
 *   steering PWM    TIM3 CH1 PA6 (AF2), 50 Hz, 1 us resolution
 *   throttle PWM    TIM3 CH2 PA7 (AF2)
 *   wheel encoder   TIM2 (32 bit) encoder mode on PA0/PA1 (AF1), x4 counting: WENC_CPR counts
 *                   quadrature edges per revolution (4 x lines)
 *   compass         QMC5883L on I2C1 PB6 SCL / PB7 SDA (AF4), 100 kHz, X forward, Y right, Z down
 *   gyro            none: the firmware differentiates the compass heading
 *   clock           SysTick 1 kHz
 *
 * Not verified on hardware in this repository (no board here): it builds with -Werror; see
 * firmware/README.md "Cross build".
 */
#include <math.h>
#include <stdint.h>

#include "fw.h"
#include "hal.h"

#define REG(addr) (*(volatile uint32_t *)(addr))

#define RCC_BASE 0x40023800u
#define RCC_AHB1ENR REG(RCC_BASE + 0x30u)
#define RCC_APB1ENR REG(RCC_BASE + 0x40u)
#define RCC_APB2ENR REG(RCC_BASE + 0x44u)

#define GPIOA_BASE 0x40020000u
#define GPIOB_BASE 0x40020400u
#define GPIO_MODER(b) REG((b) + 0x00u)
#define GPIO_OTYPER(b) REG((b) + 0x04u)
#define GPIO_PUPDR(b) REG((b) + 0x0Cu)
#define GPIO_AFRL(b) REG((b) + 0x20u)
#define GPIO_AFRH(b) REG((b) + 0x24u)

#define USART1_BASE 0x40011000u
#define USART_SR REG(USART1_BASE + 0x00u)
#define USART_DR REG(USART1_BASE + 0x04u)
#define USART_BRR REG(USART1_BASE + 0x08u)
#define USART_CR1 REG(USART1_BASE + 0x0Cu)

#define TIM2_BASE 0x40000000u
#define TIM3_BASE 0x40000400u
#define TIM_CR1(b) REG((b) + 0x00u)
#define TIM_SMCR(b) REG((b) + 0x08u)
#define TIM_EGR(b) REG((b) + 0x14u)
#define TIM_CCMR1(b) REG((b) + 0x18u)
#define TIM_CCER(b) REG((b) + 0x20u)
#define TIM_CNT(b) REG((b) + 0x24u)
#define TIM_PSC(b) REG((b) + 0x28u)
#define TIM_ARR(b) REG((b) + 0x2Cu)
#define TIM_CCR1(b) REG((b) + 0x34u)
#define TIM_CCR2(b) REG((b) + 0x38u)

#define I2C1_BASE 0x40005400u
#define I2C_CR1 REG(I2C1_BASE + 0x00u)
#define I2C_CR2 REG(I2C1_BASE + 0x04u)
#define I2C_DR REG(I2C1_BASE + 0x10u)
#define I2C_SR1 REG(I2C1_BASE + 0x14u)
#define I2C_SR2 REG(I2C1_BASE + 0x18u)
#define I2C_CCR REG(I2C1_BASE + 0x1Cu)
#define I2C_TRISE REG(I2C1_BASE + 0x20u)

#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define NVIC_ISER1 REG(0xE000E104u)
#define SCB_CPACR REG(0xE000ED88u)

#define HCLK_HZ 16000000u
#define UART_BAUD 115200u
#define USART1_IRQN 37u

#define QMC_ADDR 0x0Du
#define I2C_SPIN_LIMIT 20000u
#define COMPASS_PERIOD_MS 20u
#define COMPASS_STALE_MS 200u

/* ---- clock ------------------------------------------------------------------------------ */

static volatile uint32_t g_ms;

void SysTick_Handler(void);
void SysTick_Handler(void) { g_ms++; }

uint32_t hal_millis(void) { return g_ms; }

/* ---- UART: single-producer single-consumer rings between main loop and ISR --------------- */

#define RING 1024u /* power of two */
static volatile uint8_t rx_ring[RING], tx_ring[RING];
static volatile uint32_t rx_head, rx_tail, tx_head, tx_tail;

void USART1_IRQHandler(void);
void USART1_IRQHandler(void)
{
    const uint32_t sr = USART_SR;
    if (sr & ((1u << 5) | (1u << 3))) { /* RXNE or overrun: reading DR clears both */
        const uint8_t c = (uint8_t)USART_DR;
        const uint32_t next = (rx_head + 1u) & (RING - 1u);
        if (next != rx_tail) {
            rx_ring[rx_head] = c;
            rx_head = next;
        }
    }
    if ((sr & (1u << 7)) && (USART_CR1 & (1u << 7))) { /* TXE with TXEIE */
        if (tx_tail != tx_head) {
            USART_DR = tx_ring[tx_tail];
            tx_tail = (tx_tail + 1u) & (RING - 1u);
        } else {
            USART_CR1 &= ~(1u << 7);
        }
    }
}

size_t hal_uart_read(uint8_t *buf, size_t max)
{
    size_t n = 0;
    while (n < max && rx_tail != rx_head) {
        buf[n++] = rx_ring[rx_tail];
        rx_tail = (rx_tail + 1u) & (RING - 1u);
    }
    return n;
}

size_t hal_uart_write(const uint8_t *buf, size_t len)
{
    size_t n = 0;
    while (n < len) {
        const uint32_t next = (tx_head + 1u) & (RING - 1u);
        if (next == tx_tail) {
            break; /* full: the rest is dropped, as the HAL contract says */
        }
        tx_ring[tx_head] = buf[n++];
        tx_head = next;
    }
    USART_CR1 |= (1u << 7); /* TXEIE */
    return n;
}

/* ---- PWM, encoder ------------------------------------------------------------------------ */

void hal_pwm_write(hal_pwm_channel_t channel, uint16_t pulse_us)
{
    if (pulse_us < 800u || pulse_us > 2200u) {
        pulse_us = FW_PWM_TRIM_US;
    }
    if (channel == HAL_PWM_STEERING) {
        TIM_CCR1(TIM3_BASE) = pulse_us;
    } else if (channel == HAL_PWM_THROTTLE) {
        TIM_CCR2(TIM3_BASE) = pulse_us;
    }
}

bool hal_encoder_read(int32_t *ticks)
{
    *ticks = (int32_t)TIM_CNT(TIM2_BASE);
    return true; /* a quadrature counter cannot go stale; a broken wire reads as standstill */
}

bool hal_gyro_read(float *yaw_rate_rad_s)
{
    (void)yaw_rate_rad_s;
    return false;
}

/* ---- compass: QMC5883L, polled with bounded waits ----------------------------------------- */

static float g_heading_rad;
static uint32_t g_compass_ms;
static bool g_compass_ok;
static uint32_t g_compass_next_ms;

static bool i2c_wait_sr1(uint32_t mask)
{
    for (uint32_t i = 0; i < I2C_SPIN_LIMIT; i++) {
        const uint32_t sr1 = I2C_SR1;
        if (sr1 & (1u << 10)) { /* AF: no acknowledge */
            I2C_SR1 = ~(1u << 10);
            return false;
        }
        if (sr1 & mask) {
            return true;
        }
    }
    return false;
}

static bool i2c_start(uint8_t addr_rw)
{
    I2C_CR1 |= (1u << 8); /* START */
    if (!i2c_wait_sr1(1u << 0)) { /* SB */
        return false;
    }
    I2C_DR = addr_rw;
    if (!i2c_wait_sr1(1u << 1)) { /* ADDR */
        return false;
    }
    return true;
}

static void i2c_stop(void) { I2C_CR1 |= (1u << 9); }

static bool i2c_write_reg(uint8_t reg, uint8_t value)
{
    bool ok = i2c_start((uint8_t)(QMC_ADDR << 1));
    if (ok) {
        (void)I2C_SR2; /* clear ADDR */
        I2C_DR = reg;
        ok = i2c_wait_sr1(1u << 7); /* TXE */
        if (ok) {
            I2C_DR = value;
            ok = i2c_wait_sr1(1u << 2); /* BTF */
        }
    }
    i2c_stop();
    return ok;
}

/* Read n >= 3 bytes from reg (RM0383 master receiver, the N > 2 procedure). */
static bool i2c_read_regs(uint8_t reg, uint8_t *out, uint32_t n)
{
    bool ok = i2c_start((uint8_t)(QMC_ADDR << 1));
    if (ok) {
        (void)I2C_SR2;
        I2C_DR = reg;
        ok = i2c_wait_sr1(1u << 2); /* BTF */
    }
    if (ok) {
        I2C_CR1 |= (1u << 10); /* ACK */
        ok = i2c_start((uint8_t)((QMC_ADDR << 1) | 1u));
    }
    if (ok) {
        (void)I2C_SR2;
        uint32_t i = 0;
        while (ok && i < n - 3u) {
            ok = i2c_wait_sr1(1u << 6); /* RXNE */
            if (ok) {
                out[i++] = (uint8_t)I2C_DR;
            }
        }
        if (ok) {
            ok = i2c_wait_sr1(1u << 2); /* BTF: N-2 in DR, N-1 in the shift register */
        }
        if (ok) {
            I2C_CR1 &= ~(1u << 10);
            out[i++] = (uint8_t)I2C_DR;
            i2c_stop();
            ok = i2c_wait_sr1(1u << 2);
            if (ok) {
                out[i++] = (uint8_t)I2C_DR;
                ok = i2c_wait_sr1(1u << 6);
                if (ok) {
                    out[i++] = (uint8_t)I2C_DR;
                }
            }
            return ok;
        }
    }
    i2c_stop();
    return false;
}

static void compass_poll(void)
{
    const uint32_t now = hal_millis();
    if ((int32_t)(now - g_compass_next_ms) < 0) {
        return;
    }
    g_compass_next_ms = now + COMPASS_PERIOD_MS;
    uint8_t b[6];
    if (i2c_read_regs(0x00u, b, 6u)) {
        const int16_t mx = (int16_t)(b[0] | (b[1] << 8));
        const int16_t my = (int16_t)(b[2] | (b[3] << 8));
        if (mx != 0 || my != 0) {
            /* body X forward, Y right: heading clockwise from magnetic north */
            float h = atan2f(-(float)my, (float)mx);
            if (h < 0.0f) {
                h += 6.2831853f;
            }
            g_heading_rad = h;
            g_compass_ms = now;
            g_compass_ok = true;
        }
    }
}

bool hal_compass_read(float *heading_rad)
{
    if (!g_compass_ok || (hal_millis() - g_compass_ms) > COMPASS_STALE_MS) {
        return false;
    }
    *heading_rad = g_heading_rad;
    return true;
}

/* ---- init ------------------------------------------------------------------------------- */

static void gpio_af(uint32_t base, uint32_t pin, uint32_t af)
{
    GPIO_MODER(base) = (GPIO_MODER(base) & ~(3u << (2u * pin))) | (2u << (2u * pin));
    if (pin < 8u) {
        GPIO_AFRL(base) = (GPIO_AFRL(base) & ~(15u << (4u * pin))) | (af << (4u * pin));
    } else {
        GPIO_AFRH(base) = (GPIO_AFRH(base) & ~(15u << (4u * (pin - 8u)))) | (af << (4u * (pin - 8u)));
    }
}

static void board_init(void)
{
    SCB_CPACR |= (0xFu << 20); /* FPU: the build uses hard float */
    RCC_AHB1ENR |= (1u << 0) | (1u << 1);
    RCC_APB1ENR |= (1u << 0) | (1u << 1) | (1u << 21);
    RCC_APB2ENR |= (1u << 4);

    SYST_RVR = HCLK_HZ / 1000u - 1u;
    SYST_CVR = 0;
    SYST_CSR = 7u; /* processor clock, interrupt, enable */

    gpio_af(GPIOA_BASE, 9, 7);
    gpio_af(GPIOA_BASE, 10, 7);
    USART_BRR = (HCLK_HZ + UART_BAUD / 2u) / UART_BAUD;
    USART_CR1 = (1u << 13) | (1u << 3) | (1u << 2) | (1u << 5);
    NVIC_ISER1 = 1u << (USART1_IRQN - 32u);

    gpio_af(GPIOA_BASE, 6, 2);
    gpio_af(GPIOA_BASE, 7, 2);
    TIM_PSC(TIM3_BASE) = HCLK_HZ / 1000000u - 1u; /* 1 us ticks */
    TIM_ARR(TIM3_BASE) = 20000u - 1u;             /* 50 Hz */
    TIM_CCMR1(TIM3_BASE) = (6u << 4) | (1u << 3) | (6u << 12) | (1u << 11); /* PWM1, preload */
    TIM_CCER(TIM3_BASE) = (1u << 0) | (1u << 4);
    TIM_CCR1(TIM3_BASE) = FW_PWM_TRIM_US;
    TIM_CCR2(TIM3_BASE) = FW_PWM_TRIM_US;
    TIM_EGR(TIM3_BASE) = 1u;
    TIM_CR1(TIM3_BASE) = (1u << 7) | 1u;

    gpio_af(GPIOA_BASE, 0, 1);
    gpio_af(GPIOA_BASE, 1, 1);
    GPIO_PUPDR(GPIOA_BASE) |= (1u << 0) | (1u << 2); /* pull-ups for open-collector encoders */
    TIM_ARR(TIM2_BASE) = 0xFFFFFFFFu;
    TIM_CCMR1(TIM2_BASE) = (1u << 0) | (1u << 8); /* CC1S = TI1, CC2S = TI2 */
    TIM_SMCR(TIM2_BASE) = 3u;                      /* encoder mode 3: both edges of both inputs */
    TIM_CR1(TIM2_BASE) = 1u;

    gpio_af(GPIOB_BASE, 6, 4);
    gpio_af(GPIOB_BASE, 7, 4);
    GPIO_OTYPER(GPIOB_BASE) |= (1u << 6) | (1u << 7);
    I2C_CR1 = 0;
    I2C_CR2 = HCLK_HZ / 1000000u;
    I2C_CCR = HCLK_HZ / (2u * 100000u);
    I2C_TRISE = HCLK_HZ / 1000000u + 1u;
    I2C_CR1 = 1u;
    (void)i2c_write_reg(0x0Bu, 0x01u); /* SET/RESET period */
    (void)i2c_write_reg(0x09u, 0x1Du); /* continuous, 200 Hz, 8 G, OSR 512 */
}

int main(void)
{
    static fw_t fw;
    board_init();
    fw_init(&fw, 1, 1);
    for (;;) {
        compass_poll();
        fw_poll(&fw);
    }
}
