# DEM engine and virtual tests. Knows nothing of HTTP, SQL or NLopt.
file(GLOB SOLVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(conedem_solver STATIC ${SOLVER_SOURCES})
target_include_directories(conedem_solver PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(conedem_solver PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json Threads::Threads)
if(OpenMP_CXX_FOUND)
  target_link_libraries(conedem_solver PUBLIC OpenMP::OpenMP_CXX)
endif()
# Numerics stay IEEE (no fast-math, no FMA contraction: results repeat bit for bit on any x86-64);
# sqrt need not set errno and floating-point exceptions never trap, which lets the contact law's
# selects vectorise. Neither changes a result.
target_compile_options(conedem_solver PRIVATE -fno-math-errno -fno-trapping-math -ffp-contract=off)
