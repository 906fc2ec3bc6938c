# The only code that speaks SQL.
file(GLOB DB_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(conedem_db STATIC ${DB_SOURCES})
target_include_directories(conedem_db PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(conedem_db PUBLIC SQLite::SQLite3 nlohmann_json::nlohmann_json)
