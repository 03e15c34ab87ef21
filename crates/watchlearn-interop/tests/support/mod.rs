pub mod bag_writer;
