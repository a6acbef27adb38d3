//! The documentation against the code: the book and the shipped viewer layouts.

mod book;
mod layouts;
