# The kernel test suites run on a GPU (sourced by gpu.sh and device-pack.sh): every kernel against
# its CPU reference, with the adapter's own kernel profile.
kernel_tests=(activation_grad batch_norm batch_norm_train conv2d conv2d_grad elementwise
    grid_sample grid_sample_grad pool pool_grad upsample upsample_grad loss optim augment
    recorder uv parity)
