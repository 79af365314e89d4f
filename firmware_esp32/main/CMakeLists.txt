idf_component_register(SRCS "main.c"
                       INCLUDE_DIRS "."
                       REQUIRES core driver esp_timer)
