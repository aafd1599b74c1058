//! System tests: every process is a real OS process, the line a real
//! pseudo-terminal, the messages real iceoryx2 shared memory. One module per
//! topic; each test runs under its own instance name so they run side by side.

mod acquisition;
mod board_sim;
mod commission;
mod config;
mod diagnosis;
mod install;
mod line;
mod package;
mod pipeline;
mod plant;
mod plant_link;
mod resilience;
mod unattended;
