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

/* The glitch filter width is tombo_glitch_ns(ppr, TOMBO_MAX_RPM) (core): half the shortest channel
 * level at TOMBO_MAX_RPM, clamped to the 12.8 us the PCNT hardware takes. */

static const int tombo_gpio_a[4] = {CONFIG_TOMBO_GPIO_ROTOR1_A, CONFIG_TOMBO_GPIO_ROTOR2_A,
                                    CONFIG_TOMBO_GPIO_ROTOR3_A, CONFIG_TOMBO_GPIO_ROTOR4_A};
static const int tombo_gpio_b[4] = {CONFIG_TOMBO_GPIO_ROTOR1_B, CONFIG_TOMBO_GPIO_ROTOR2_B,
                                    CONFIG_TOMBO_GPIO_ROTOR3_B, CONFIG_TOMBO_GPIO_ROTOR4_B};

/* The AMT10's index (Z) channel, one pulse a revolution at a fixed blade angle: all four wired, or the
 * board refuses INDEX_ENABLE and the station keeps to the hub rule. GPIOs 34-39 are input-only: enough. */
static const int tombo_gpio_index[4] = {CONFIG_TOMBO_GPIO_ROTOR1_INDEX, CONFIG_TOMBO_GPIO_ROTOR2_INDEX,
                                        CONFIG_TOMBO_GPIO_ROTOR3_INDEX, CONFIG_TOMBO_GPIO_ROTOR4_INDEX};
#define TOMBO_INDEX_WIRED                                                                                  \
    (CONFIG_TOMBO_GPIO_ROTOR1_INDEX >= 0 && CONFIG_TOMBO_GPIO_ROTOR2_INDEX >= 0 &&                       \
     CONFIG_TOMBO_GPIO_ROTOR3_INDEX >= 0 && CONFIG_TOMBO_GPIO_ROTOR4_INDEX >= 0)

#endif
