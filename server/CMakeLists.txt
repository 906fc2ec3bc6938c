# CLI and (later) the REST service. Thin: parses, validates, calls the libraries.
file(GLOB SERVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
list(FILTER SERVER_SOURCES EXCLUDE REGEX ".*/main\\.cpp$")
add_library(conedem_server STATIC ${SERVER_SOURCES})
target_include_directories(conedem_server PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(conedem_server PUBLIC conedem_optimizer conedem_db PkgConfig::HTTPLIB)
target_compile_definitions(conedem_server PUBLIC CONEDEM_VERSION="${PROJECT_VERSION}"
                           CONEDEM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

add_executable(conedem main.cpp)
target_link_libraries(conedem PRIVATE conedem_server)
set_target_properties(conedem PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
