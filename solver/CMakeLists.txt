# DEM engine and virtual tests. Knows nothing of HTTP, SQL or NLopt.
file(GLOB SOLVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(conedem_solver STATIC ${SOLVER_SOURCES})
target_include_directories(conedem_solver PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(conedem_solver PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json Threads::Threads)
