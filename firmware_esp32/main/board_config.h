/*
 * Pin map and encoder configuration in one place. Values come from Kconfig
 * (`idf.py menuconfig` -> "Tombo encoder board"); rotor numbering is PX4 quad-X:
 * 1 front-right, 2 rear-left, 3 front-left, 4 rear-right.
 */
#ifndef TOMBO_BOARD_CONFIG_H
#define TOMBO_BOARD_CONFIG_H

#include "sdkconfig.h"

#define TOMBO_UART_PORT UART_NUM_0
#define TOMBO_UART_BAUD CONFIG_TOMBO_UART_BAUD
#define TOMBO_BOOT_RATE_HZ CONFIG_TOMBO_RATE_HZ
#define TOMBO_BOOT_PPR CONFIG_TOMBO_PPR
#define TOMBO_MAX_RPM CONFIG_TOMBO_MAX_RPM

/* PCNT counters are 16-bit; the watch points fire before they saturate. */
#define TOMBO_PCNT_HIGH_LIMIT 30000
#define TOMBO_PCNT_LOW_LIMIT (-30000)

/*
 * Glitch filter: at TOMBO_MAX_RPM a channel level lasts half a pulse period,
 * 60e9 / (rpm * ppr * 2) ns (1953 ns at 7500 rpm, 2048 PPR). Reject anything
 * shorter than half of that, so real edges always pass.
 */
#define TOMBO_GLITCH_NS(ppr) ((uint32_t)(60000000000ULL / ((unsigned long long)TOMBO_MAX_RPM * (ppr) * 2ULL) / 2ULL))

static const int tombo_gpio_a[4] = {CONFIG_TOMBO_GPIO_ROTOR1_A, CONFIG_TOMBO_GPIO_ROTOR2_A,
                                    CONFIG_TOMBO_GPIO_ROTOR3_A, CONFIG_TOMBO_GPIO_ROTOR4_A};
static const int tombo_gpio_b[4] = {CONFIG_TOMBO_GPIO_ROTOR1_B, CONFIG_TOMBO_GPIO_ROTOR2_B,
                                    CONFIG_TOMBO_GPIO_ROTOR3_B, CONFIG_TOMBO_GPIO_ROTOR4_B};

#endif
