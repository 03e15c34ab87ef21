pub mod bag_writer;
// Each test binary uses part of the writers.
#[allow(dead_code)]
pub mod db3_writer;
