# Calibration, metrics, measured profiles, gap diagnosis. Drives the solver; no HTTP, no SQL.
file(GLOB OPTIMIZER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(conedem_optimizer STATIC ${OPTIMIZER_SOURCES})
target_include_directories(conedem_optimizer PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(conedem_optimizer PUBLIC conedem_solver conedem_db NLopt::nlopt)
