//! The speed and quality cases of `robct bench`, one module per subsystem timed: the
//! projector and CG ([`projector`]), the reconstruction methods' PSNR ([`quality`]),
//! calibration ([`calibrate`]), the renderer ([`render`]), IK ([`robot`]), and the
//! collision scene and planner ([`robot_scene`]).

pub mod calibrate;
pub mod projector;
pub mod quality;
pub mod render;
pub mod robot;
pub mod robot_scene;
