/* ESP-IDF v5 esp_attr.h: declarations only (host shim). */
#pragma once
#define IRAM_ATTR
