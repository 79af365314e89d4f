# The portable core as an ESP-IDF component (the host build uses host/Makefile instead).
idf_component_register(SRCS "tombo_proto.c" INCLUDE_DIRS ".")
