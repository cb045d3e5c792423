/* STM32F407 board support; see bsp.h and docs/firmware.md. Register names: stm32f407.h (RM0090). */
#include "bsp.h"

#include "stm32f407.h"

/* Pins (docs/firmware.md "Pin map") */
#define PIN_USART1_TX 9u        /* PA9, AF7 */
#define PIN_USART1_RX 10u       /* PA10, AF7 */
#define PIN_ENC_RIGHT_A 0u      /* PA0, TIM5_CH1, AF2 */
#define PIN_ENC_RIGHT_B 1u      /* PA1, TIM5_CH2, AF2 */
#define PIN_ENC_LEFT_A 5u       /* PA5, TIM2_CH1, AF1 */
#define PIN_ENC_LEFT_B 3u       /* PB3, TIM2_CH2, AF1 */
#define PIN_VBUS 2u             /* PC2, ADC123_IN12 */
#define ADC_CHANNEL_VBUS 12u
#define PIN_ESTOP 13u           /* PC13, input with pull-up: a normally-closed button to ground */
#define PIN_EN_LEFT 7u          /* PE7: R_EN + L_EN of the left BTS7960 */
#define PIN_EN_RIGHT 8u         /* PE8: R_EN + L_EN of the right BTS7960 */
#define PIN_PWM_LEFT_R 9u       /* PE9, TIM1_CH1: left RPWM (forward) */
#define PIN_PWM_LEFT_L 11u      /* PE11, TIM1_CH2: left LPWM */
#define PIN_PWM_RIGHT_R 13u     /* PE13, TIM1_CH3: right RPWM (backward: the right motor is mirrored) */
#define PIN_PWM_RIGHT_L 14u     /* PE14, TIM1_CH4: right LPWM (forward) */

#define PWM_PERIOD_TICKS 8400u  /* TIM1 at 168 MHz: 20 kHz, inside the BTS7960's 25 kHz */
#define VBUS_DIVIDER 11.0f      /* 47 kΩ over 4.7 kΩ */
#define ADC_VOLTS_PER_COUNT (3.3f / 4095.0f)
#define IWDG_RELOAD_MS 50u      /* LSI 32 kHz / 32 = 1 kHz ticks (LSI spread: 34 ... 94 ms) */
#define DMA_STREAM_RX 2u
#define DMA_STREAM_TX 7u

static uint8_t rx_ring[WMR_RX_RING_BYTES];
static size_t rx_read;
static uint32_t rx_last_poll_us;
static bool rx_polled;
static uint16_t clock_last;
static uint32_t clock_now;

static void pin_mode(unsigned port, unsigned pin, unsigned mode)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << 2 * pin)) | mode << 2 * pin;
}

static void pin_af(unsigned port, unsigned pin, unsigned af)
{
    GPIO_AFR(port, pin) = (GPIO_AFR(port, pin) & ~(0xFu << 4 * (pin % 8))) | af << 4 * (pin % 8);
    pin_mode(port, pin, GPIO_MODE_AF);
}

static void pin_write(unsigned port, unsigned pin, bool high)
{
    GPIO_BSRR(port) = high ? 1u << pin : 1u << (pin + 16);
}

/* 168 MHz SYSCLK from the 8 MHz crystal: PLL M = 8, N = 336, P = 2 (Q = 7: 48 MHz); AHB 168 MHz,
 * APB1 42 MHz (its timers 84 MHz), APB2 84 MHz (its timers 168 MHz); 5 flash wait states (RM0090
 * §3.5.1 Table 10, 2.7-3.6 V). Without a crystal it stays on the 16 MHz HSI and the link's baud
 * rate is wrong, which the host sees as silence: there is no safe way to run half-clocked. */
static void clock_init(void)
{
    RCC_CR |= RCC_CR_HSEON;
    for (uint32_t wait = 0; !(RCC_CR & RCC_CR_HSERDY); wait++)
        if (wait > 1000000u)
            return;
    RCC_PLLCFGR = RCC_PLLCFGR_VALUE(8u, 336u, 2u, 7u) | RCC_PLLCFGR_SRC_HSE;
    RCC_CR |= RCC_CR_PLLON;
    while (!(RCC_CR & RCC_CR_PLLRDY)) {
    }
    FLASH_ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    RCC_CFGR = RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2 | RCC_CFGR_SW_PLL;
    while ((RCC_CFGR & RCC_CFGR_SWS_MASK) != RCC_CFGR_SWS_PLL) {
    }
}

static void gpio_init(void)
{
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIO(PORT_A) | RCC_AHB1ENR_GPIO(PORT_B) | RCC_AHB1ENR_GPIO(PORT_C)
                   | RCC_AHB1ENR_GPIO(PORT_E) | RCC_AHB1ENR_DMA2EN;
    /* bridges off before anything else (the board's pull-downs hold them off through reset) */
    pin_write(PORT_E, PIN_EN_LEFT, false);
    pin_write(PORT_E, PIN_EN_RIGHT, false);
    pin_mode(PORT_E, PIN_EN_LEFT, GPIO_MODE_OUTPUT);
    pin_mode(PORT_E, PIN_EN_RIGHT, GPIO_MODE_OUTPUT);
    GPIO_PUPDR(PORT_C) = (GPIO_PUPDR(PORT_C) & ~(3u << 2 * PIN_ESTOP)) | GPIO_PULL_UP << 2 * PIN_ESTOP;
    pin_mode(PORT_C, PIN_ESTOP, GPIO_MODE_INPUT);
    pin_mode(PORT_C, PIN_VBUS, GPIO_MODE_ANALOG);
    pin_af(PORT_A, PIN_USART1_TX, 7u);
    pin_af(PORT_A, PIN_USART1_RX, 7u);
    pin_af(PORT_A, PIN_ENC_RIGHT_A, 2u);
    pin_af(PORT_A, PIN_ENC_RIGHT_B, 2u);
    pin_af(PORT_A, PIN_ENC_LEFT_A, 1u);
    pin_af(PORT_B, PIN_ENC_LEFT_B, 1u);
    pin_af(PORT_E, PIN_PWM_LEFT_R, 1u);
    pin_af(PORT_E, PIN_PWM_LEFT_L, 1u);
    pin_af(PORT_E, PIN_PWM_RIGHT_R, 1u);
    pin_af(PORT_E, PIN_PWM_RIGHT_L, 1u);
    GPIO_OSPEEDR(PORT_A) |= 3u << 2 * PIN_USART1_TX;
}

/* TIM7 counts microseconds (84 MHz / 84); 16 bits, extended to 32 in bsp_clock_us */
static void clock_us_init(void)
{
    RCC_APB1ENR |= RCC_APB1ENR_TIM7EN;
    TIM_PSC(TIM7_BASE) = 84u - 1u;
    TIM_ARR(TIM7_BASE) = 0xFFFFu;
    TIM_EGR(TIM7_BASE) = TIM_EGR_UG;
    TIM_CR1(TIM7_BASE) = TIM_CR1_CEN;
    clock_last = (uint16_t)TIM_CNT(TIM7_BASE);
}

uint32_t bsp_clock_us(void)
{
    uint16_t count = (uint16_t)TIM_CNT(TIM7_BASE);
    clock_now += (uint16_t)(count - clock_last);
    clock_last = count;
    return clock_now;
}

static void encoder_init(uint32_t timer, bool inverted)
{
    TIM_SMCR(timer) = TIM_SMCR_SMS_ENCODER3;
    TIM_CCMR1(timer) = TIM_CCMR_CC1S_TI1 | TIM_CCMR_CC2S_TI2 | TIM_CCMR_IC1F(3u) | TIM_CCMR_IC2F(3u);
    TIM_CCER(timer) = inverted ? TIM_CCER_CC1P : 0u;   /* TI1 inverted: counts the other way */
    TIM_ARR(timer) = 0xFFFFFFFFu;
    TIM_CNT(timer) = 0;
    TIM_CR1(timer) = TIM_CR1_CEN;
}

static void pwm_init(void)
{
    RCC_APB2ENR |= RCC_APB2ENR_TIM1EN;
    TIM_PSC(TIM1_BASE) = 0;
    TIM_ARR(TIM1_BASE) = PWM_PERIOD_TICKS - 1u;
    TIM_CCMR1(TIM1_BASE) = TIM_CCMR_OC1_PWM1 | TIM_CCMR_OC2_PWM1;
    TIM_CCMR2(TIM1_BASE) = TIM_CCMR_OC1_PWM1 | TIM_CCMR_OC2_PWM1;   /* same layout for CH3, CH4 */
    for (unsigned ch = 1; ch <= 4; ch++)
        TIM_CCR(TIM1_BASE, ch) = 0;
    TIM_CCER(TIM1_BASE) = TIM_CCER_CC1E | TIM_CCER_CC2E | TIM_CCER_CC3E | TIM_CCER_CC4E;
    TIM_BDTR(TIM1_BASE) = TIM_BDTR_MOE;
    TIM_EGR(TIM1_BASE) = TIM_EGR_UG;
    TIM_CR1(TIM1_BASE) = TIM_CR1_ARPE | TIM_CR1_CEN;
}

/* USART1 at 921600 baud on APB2 (84 MHz): USARTDIV = 84e6 / (16 · 921600) = 5.6875 (0x5B, +0.16 %);
 * reception by DMA into a circular ring, transmission by DMA from the core's transmit buffer */
static void usart_init(void)
{
    RCC_APB2ENR |= RCC_APB2ENR_USART1EN;
    USART1_BRR = 0x5Bu;
    USART1_CR3 = USART_CR3_DMAR | USART_CR3_DMAT;
    DMA2_S_CR(DMA_STREAM_RX) = 0;
    DMA2_LIFCR = DMA_LIFCR_STREAM2_ALL;
    DMA2_S_PAR(DMA_STREAM_RX) = (uint32_t)&USART1_DR;
    DMA2_S_M0AR(DMA_STREAM_RX) = (uint32_t)rx_ring;
    DMA2_S_NDTR(DMA_STREAM_RX) = WMR_RX_RING_BYTES;
    DMA2_S_CR(DMA_STREAM_RX) = DMA_CR_CHSEL(4u) | DMA_CR_PL_HIGH | DMA_CR_MINC | DMA_CR_CIRC | DMA_CR_DIR_P2M | DMA_CR_EN;
    DMA2_S_CR(DMA_STREAM_TX) = 0;
    DMA2_S_PAR(DMA_STREAM_TX) = (uint32_t)&USART1_DR;
    USART1_CR1 = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE;
}

static void adc_init(void)
{
    RCC_APB2ENR |= RCC_APB2ENR_ADC1EN;
    ADC_CCR = ADC_CCR_ADCPRE_DIV4;                 /* 21 MHz */
    ADC1_SMPR1 = 7u << 3 * (ADC_CHANNEL_VBUS - 10u);   /* 480 cycles */
    ADC1_SQR1 = 0;                                 /* one conversion */
    ADC1_SQR3 = ADC_CHANNEL_VBUS;
    ADC1_CR2 = ADC_CR2_ADON | ADC_CR2_CONT;
    ADC1_CR2 |= ADC_CR2_SWSTART;                   /* continuous: DR always holds a fresh sample */
}

static void watchdog_init(void)
{
    IWDG_KR = IWDG_KEY_START;
    IWDG_KR = IWDG_KEY_UNLOCK;
    IWDG_PR = 3u;                                  /* /32 */
    IWDG_RLR = IWDG_RELOAD_MS;
    while (IWDG_SR) {
    }
    IWDG_KR = IWDG_KEY_REFRESH;
}

void bsp_init(void)
{
    clock_init();
    gpio_init();
    clock_us_init();
    RCC_APB1ENR |= RCC_APB1ENR_TIM2EN | RCC_APB1ENR_TIM5EN;
    encoder_init(TIM2_BASE, false);
    encoder_init(TIM5_BASE, true);                 /* the right encoder is mounted mirrored */
    pwm_init();
    usart_init();
    adc_init();
    watchdog_init();
}

uint32_t bsp_board_id(void)
{
    const volatile uint8_t *uid = (const volatile uint8_t *)UID_BASE;
    uint32_t crc = 0xFFFFFFFFu;                    /* CRC-32 (IEEE 802.3, reflected), as zlib.crc32 */
    for (unsigned i = 0; i < 12; i++) {
        crc ^= uid[i];
        for (int bit = 0; bit < 8; bit++)
            crc = (crc & 1u) ? (crc >> 1) ^ 0xEDB88320u : crc >> 1;
    }
    return ~crc;
}

void bsp_watchdog_refresh(void) { IWDG_KR = IWDG_KEY_REFRESH; }

size_t bsp_rx_take(const uint8_t **data, bool *overflowed, uint32_t now_us)
{
    size_t write = WMR_RX_RING_BYTES - DMA2_S_NDTR(DMA_STREAM_RX);
    if (write >= WMR_RX_RING_BYTES)
        write = 0;
    /* the ring fills in 5.5 ms at the full line rate: bytes that arrived over a longer gap between
     * polls may have overrun it (a whole number of laps would go unseen: the IWDG bounds such stalls) */
    *overflowed = rx_polled && write != rx_read
                  && now_us - rx_last_poll_us > WMR_RX_RING_BYTES * 10u * 1000000u / WMR_HOST_BAUD;
    rx_polled = true;
    rx_last_poll_us = now_us;
    size_t end = write >= rx_read ? write : WMR_RX_RING_BYTES;
    *data = rx_ring + rx_read;
    size_t n = end - rx_read;
    rx_read = end % WMR_RX_RING_BYTES;
    return n;
}

bool bsp_tx_idle(void) { return !(DMA2_S_CR(DMA_STREAM_TX) & DMA_CR_EN); }

void bsp_tx_start(const uint8_t *data, size_t len)
{
    DMA2_HIFCR = DMA_HIFCR_STREAM7_ALL;
    DMA2_S_M0AR(DMA_STREAM_TX) = (uint32_t)data;
    DMA2_S_NDTR(DMA_STREAM_TX) = len;
    DMA2_S_CR(DMA_STREAM_TX) = DMA_CR_CHSEL(4u) | DMA_CR_PL_HIGH | DMA_CR_MINC | DMA_CR_DIR_M2P | DMA_CR_EN;
}

uint32_t bsp_encoder_left(void) { return TIM_CNT(TIM2_BASE); }
uint32_t bsp_encoder_right(void) { return TIM_CNT(TIM5_BASE); }

float bsp_bus_voltage_v(void) { return (float)(ADC1_DR & 0xFFFu) * ADC_VOLTS_PER_COUNT * VBUS_DIVIDER; }

bool bsp_estop_pressed(void) { return (GPIO_IDR(PORT_C) >> PIN_ESTOP) & 1u; }   /* open = pressed */

static uint32_t pwm_ticks(float duty)
{
    float magnitude = duty < 0.0f ? -duty : duty;
    if (magnitude > 1.0f)
        magnitude = 1.0f;
    return (uint32_t)(magnitude * (float)PWM_PERIOD_TICKS + 0.5f);
}

/* BTS7960: RPWM drives one way, LPWM the other, the idle side held low; both off = coast */
void bsp_drive(bool enable, float duty_left, float duty_right)
{
    if (!enable)
        duty_left = duty_right = 0.0f;
    TIM_CCR(TIM1_BASE, 1) = duty_left > 0.0f ? pwm_ticks(duty_left) : 0u;
    TIM_CCR(TIM1_BASE, 2) = duty_left < 0.0f ? pwm_ticks(duty_left) : 0u;
    TIM_CCR(TIM1_BASE, 3) = duty_right < 0.0f ? pwm_ticks(duty_right) : 0u;   /* mirrored */
    TIM_CCR(TIM1_BASE, 4) = duty_right > 0.0f ? pwm_ticks(duty_right) : 0u;
    uint32_t enables = 1u << PIN_EN_LEFT | 1u << PIN_EN_RIGHT;
    GPIO_BSRR(PORT_E) = enable ? enables : enables << 16;   /* both bridges in one write */
}
