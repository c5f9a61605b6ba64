//! The offdyn command line: the offline pipeline (collect, train, evaluate, report).

fn main() {}
