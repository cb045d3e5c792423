/* The few STM32F407 registers this firmware touches, written from the reference manual RM0090
 * (rev 19): addresses from §2.3 "Memory map" (Table 1) and each peripheral's register map, bits from
 * each register's description (section cited per block). No vendor header or CMSIS is used. */
#ifndef WMR_STM32F407_H
#define WMR_STM32F407_H

#include <stdint.h>

#define REG32(address) (*(volatile uint32_t *)(address))

/* RCC, RM0090 §7.3 (base 0x4002 3800) */
#define RCC_BASE 0x40023800u
#define RCC_CR REG32(RCC_BASE + 0x00)
#define RCC_PLLCFGR REG32(RCC_BASE + 0x04)
#define RCC_CFGR REG32(RCC_BASE + 0x08)
#define RCC_AHB1ENR REG32(RCC_BASE + 0x30)
#define RCC_APB1ENR REG32(RCC_BASE + 0x40)
#define RCC_APB2ENR REG32(RCC_BASE + 0x44)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_PLLCFGR_SRC_HSE (1u << 22)
#define RCC_PLLCFGR_VALUE(m, n, p, q) ((m) | (n) << 6 | (((p) / 2u - 1u) << 16) | (q) << 24)
#define RCC_CFGR_SW_PLL 2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_PPRE1_DIV4 (5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (4u << 13)
#define RCC_AHB1ENR_GPIO(port) (1u << (port))   /* A = 0 ... E = 4 */
#define RCC_AHB1ENR_DMA2EN (1u << 22)
#define RCC_APB1ENR_TIM2EN (1u << 0)
#define RCC_APB1ENR_TIM5EN (1u << 3)
#define RCC_APB1ENR_TIM7EN (1u << 5)
#define RCC_APB2ENR_TIM1EN (1u << 0)
#define RCC_APB2ENR_USART1EN (1u << 4)
#define RCC_APB2ENR_ADC1EN (1u << 8)

/* FLASH interface, RM0090 §3.9 (base 0x4002 3C00) */
#define FLASH_ACR REG32(0x40023C00u)
#define FLASH_ACR_LATENCY_5WS 5u
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)

/* GPIO, RM0090 §8.4 (ports A-E at 0x4002 0000 + 0x400 each) */
#define GPIO_BASE(port) (0x40020000u + 0x400u * (port))
#define GPIO_MODER(port) REG32(GPIO_BASE(port) + 0x00)
#define GPIO_OSPEEDR(port) REG32(GPIO_BASE(port) + 0x08)
#define GPIO_PUPDR(port) REG32(GPIO_BASE(port) + 0x0C)
#define GPIO_IDR(port) REG32(GPIO_BASE(port) + 0x10)
#define GPIO_BSRR(port) REG32(GPIO_BASE(port) + 0x18)
#define GPIO_AFR(port, pin) REG32(GPIO_BASE(port) + 0x20 + 4u * ((pin) / 8u))
#define GPIO_MODE_INPUT 0u
#define GPIO_MODE_OUTPUT 1u
#define GPIO_MODE_AF 2u
#define GPIO_MODE_ANALOG 3u
#define GPIO_PULL_UP 1u
enum { PORT_A, PORT_B, PORT_C, PORT_D, PORT_E };

/* General-purpose and advanced timers, RM0090 §14.4 (TIM2-5), §17.4 (TIM1), §18.4 (TIM7) */
#define TIM1_BASE 0x40010000u
#define TIM2_BASE 0x40000000u
#define TIM5_BASE 0x40000C00u
#define TIM7_BASE 0x40001400u
#define TIM_CR1(t) REG32((t) + 0x00)
#define TIM_SMCR(t) REG32((t) + 0x08)
#define TIM_EGR(t) REG32((t) + 0x14)
#define TIM_CCMR1(t) REG32((t) + 0x18)
#define TIM_CCMR2(t) REG32((t) + 0x1C)
#define TIM_CCER(t) REG32((t) + 0x20)
#define TIM_CNT(t) REG32((t) + 0x24)
#define TIM_PSC(t) REG32((t) + 0x28)
#define TIM_ARR(t) REG32((t) + 0x2C)
#define TIM_CCR(t, ch) REG32((t) + 0x30 + 4u * (ch))   /* ch 1..4 */
#define TIM_BDTR(t) REG32((t) + 0x44)
#define TIM_CR1_CEN (1u << 0)
#define TIM_CR1_ARPE (1u << 7)
#define TIM_EGR_UG (1u << 0)
#define TIM_SMCR_SMS_ENCODER3 3u                 /* count on both edges of TI1 and TI2 (x4) */
#define TIM_CCMR_CC1S_TI1 (1u << 0)
#define TIM_CCMR_CC2S_TI2 (1u << 8)
#define TIM_CCMR_IC1F(f) ((f) << 4)
#define TIM_CCMR_IC2F(f) ((f) << 12)
#define TIM_CCMR_OC1_PWM1 (6u << 4 | 1u << 3)    /* OC1M = PWM mode 1, OC1PE preload */
#define TIM_CCMR_OC2_PWM1 (6u << 12 | 1u << 11)
#define TIM_CCER_CC1E (1u << 0)
#define TIM_CCER_CC1P (1u << 1)
#define TIM_CCER_CC2E (1u << 4)
#define TIM_CCER_CC3E (1u << 8)
#define TIM_CCER_CC4E (1u << 12)
#define TIM_BDTR_MOE (1u << 15)

/* USART1, RM0090 §30.6 (base 0x4001 1000) */
#define USART1_BASE 0x40011000u
#define USART1_SR REG32(USART1_BASE + 0x00)
#define USART1_DR REG32(USART1_BASE + 0x04)
#define USART1_BRR REG32(USART1_BASE + 0x08)
#define USART1_CR1 REG32(USART1_BASE + 0x0C)
#define USART1_CR3 REG32(USART1_BASE + 0x14)
#define USART_CR1_UE (1u << 13)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RE (1u << 2)
#define USART_CR3_DMAR (1u << 6)
#define USART_CR3_DMAT (1u << 7)

/* DMA2, RM0090 §10.5 (base 0x4002 6400); request mapping Table 43: USART1_RX = stream 2 channel 4,
 * USART1_TX = stream 7 channel 4 */
#define DMA2_BASE 0x40026400u
#define DMA2_LISR REG32(DMA2_BASE + 0x00)
#define DMA2_HISR REG32(DMA2_BASE + 0x04)
#define DMA2_LIFCR REG32(DMA2_BASE + 0x08)
#define DMA2_HIFCR REG32(DMA2_BASE + 0x0C)
#define DMA2_S_CR(s) REG32(DMA2_BASE + 0x10 + 0x18u * (s))
#define DMA2_S_NDTR(s) REG32(DMA2_BASE + 0x14 + 0x18u * (s))
#define DMA2_S_PAR(s) REG32(DMA2_BASE + 0x18 + 0x18u * (s))
#define DMA2_S_M0AR(s) REG32(DMA2_BASE + 0x1C + 0x18u * (s))
#define DMA_CR_EN (1u << 0)
#define DMA_CR_DIR_P2M (0u << 6)
#define DMA_CR_DIR_M2P (1u << 6)
#define DMA_CR_CIRC (1u << 8)
#define DMA_CR_MINC (1u << 10)
#define DMA_CR_PL_HIGH (2u << 16)
#define DMA_CR_CHSEL(c) ((c) << 25)
#define DMA_LIFCR_STREAM2_ALL (0x3Du << 16)      /* CFEIF2, CDMEIF2, CTEIF2, CHTIF2, CTCIF2 */
#define DMA_HIFCR_STREAM7_ALL (0x3Du << 22)      /* CFEIF7 ... CTCIF7 */

/* ADC1, RM0090 §13.13 (base 0x4001 2000, common registers at +0x300) */
#define ADC1_BASE 0x40012000u
#define ADC1_CR2 REG32(ADC1_BASE + 0x08)
#define ADC1_SMPR1 REG32(ADC1_BASE + 0x0C)
#define ADC1_SQR1 REG32(ADC1_BASE + 0x2C)
#define ADC1_SQR3 REG32(ADC1_BASE + 0x34)
#define ADC1_DR REG32(ADC1_BASE + 0x4C)
#define ADC_CCR REG32(ADC1_BASE + 0x304)
#define ADC_CR2_ADON (1u << 0)
#define ADC_CR2_CONT (1u << 1)
#define ADC_CR2_SWSTART (1u << 30)
#define ADC_CCR_ADCPRE_DIV4 (1u << 16)

/* IWDG, RM0090 §21.4 (base 0x4000 3000) */
#define IWDG_KR REG32(0x40003000u)
#define IWDG_PR REG32(0x40003004u)
#define IWDG_RLR REG32(0x40003008u)
#define IWDG_SR REG32(0x4000300Cu)
#define IWDG_KEY_START 0xCCCCu
#define IWDG_KEY_UNLOCK 0x5555u
#define IWDG_KEY_REFRESH 0xAAAAu

/* 96-bit unique device ID, RM0090 §39.1 */
#define UID_BASE 0x1FFF7A10u

/* Cortex-M4 system control block: CPACR (PM0214 §4.6.1) grants the FPU (CP10, CP11) */
#define SCB_CPACR REG32(0xE000ED88u)

#endif
