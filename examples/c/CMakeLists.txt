# Builds the C example against an installed voxkin:
#   cmake -S examples/c -B build -DCMAKE_PREFIX_PATH=PREFIX && cmake --build build
cmake_minimum_required(VERSION 3.16)
project(voxkin_c_example C)
find_package(voxkin 0.1 CONFIG REQUIRED)
add_executable(pipeline pipeline.c)
set_property(TARGET pipeline PROPERTY C_STANDARD 99)
target_link_libraries(pipeline PRIVATE voxkin::voxkin m)
