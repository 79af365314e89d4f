# ESP-IDF project: `idf.py set-target esp32 && idf.py build` (needs the ESP-IDF toolchain).
cmake_minimum_required(VERSION 3.16)
set(EXTRA_COMPONENT_DIRS "${CMAKE_CURRENT_LIST_DIR}/core")
include($ENV{IDF_PATH}/tools/cmake/project.cmake)
project(tombo_encoder_board)
