#include "server/commands.hpp"

int main(int argc, char** argv) { return conedem::cli::main_dispatch(argc, argv); }
