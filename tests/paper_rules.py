"""The paper's online rules written out with one-hot phi, as test oracles for the library's closed forms."""

import torch


def perceptron_update(theta_hat, obj, action, correction, lr):
    """theta_hat - lr (phi_h(a_h) phi_r(a_r)^T - phi_h(a_h) phi_r(a_c)^T)."""
    o, l = theta_hat.shape[-2:]
    phi_h = torch.nn.functional.one_hot(obj, o).to(theta_hat.dtype)
    phi_r = torch.nn.functional.one_hot(action, l).to(theta_hat.dtype)
    phi_c = torch.nn.functional.one_hot(correction, l).to(theta_hat.dtype)
    direction = phi_h.unsqueeze(-1) * phi_r.unsqueeze(-2) - phi_h.unsqueeze(-1) * phi_c.unsqueeze(-2)
    return theta_hat - lr * direction


def logistic_update(theta_hat, obj, action_mask, correction, lr):
    """theta_hat - lr phi_h(a_h) (softmax over vacant l - phi_r(a_c))^T."""
    o, l = theta_hat.shape[-2:]
    rows = torch.arange(theta_hat.shape[0], device=theta_hat.device)
    probs = torch.softmax(theta_hat[rows, obj].masked_fill(~action_mask, -torch.inf), dim=-1)
    phi_h = torch.nn.functional.one_hot(obj, o).to(theta_hat.dtype)
    phi_c = torch.nn.functional.one_hot(correction, l).to(theta_hat.dtype)
    return theta_hat - lr * phi_h.unsqueeze(-1) * (probs - phi_c).unsqueeze(-2)
