# Builds the C++ examples against an installed voxkin and OpenCV 4:
#   cmake -S examples/cpp -B build -DCMAKE_PREFIX_PATH=PREFIX && cmake --build build
cmake_minimum_required(VERSION 3.16)
project(voxkin_cpp_examples CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(voxkin 0.1 CONFIG REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs videoio video)
add_executable(dino_hull dino_hull.cpp)
target_link_libraries(dino_hull PRIVATE voxkin::voxkin opencv_core opencv_imgproc opencv_imgcodecs)
add_executable(video_capture video_capture.cpp)
target_link_libraries(video_capture PRIVATE voxkin::voxkin opencv_core opencv_imgproc opencv_videoio opencv_video)
