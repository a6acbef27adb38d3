//! The plant daemon: a pure model of the robot, mass–spring and impact (MODEL.md §1), the
//! emulated devices of the test bed, and the process loop that serves them over iceoryx2.

pub mod model;
